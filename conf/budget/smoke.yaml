# Seconds, for tests: a few batches, a few updates.
total_frames: 60
frames_per_batch: 20
init_random_frames: 20
updates_per_batch: 2
