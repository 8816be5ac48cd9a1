output: {channel: 2024-01-01}
