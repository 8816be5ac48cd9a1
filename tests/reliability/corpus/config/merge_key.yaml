base: &b {queue_max: 5}
output: {<<: *b}
