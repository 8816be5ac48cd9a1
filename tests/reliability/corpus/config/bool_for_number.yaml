output: {queue_max: true}
