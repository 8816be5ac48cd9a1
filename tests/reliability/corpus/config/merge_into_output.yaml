output: {<<: {queue_max: 5}}
