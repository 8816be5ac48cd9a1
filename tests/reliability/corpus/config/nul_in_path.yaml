inputs: {imu: {port: "/dev/tty\0USB0"}}
