inputs: &a {imu: *a}
nav: {gnss: {fix_types: &b [*b]}}
