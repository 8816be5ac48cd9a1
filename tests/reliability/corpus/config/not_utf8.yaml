output: {channel: ÿş}
