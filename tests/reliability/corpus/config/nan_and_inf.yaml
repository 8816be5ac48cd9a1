core: {sync_wait_s: .nan, max_imu_gap_s: .inf}
