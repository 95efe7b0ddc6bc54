# Reward-independent safety counts (thresholds in seconds), shared by training logs and evaluation.
ttc_thresholds: [1.5, 3.0]   # steps with time-to-collision below each
headway_thresholds: [1.0]    # steps with time headway below each
