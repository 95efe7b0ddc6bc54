# A short default budget: a few minutes on a laptop CPU with highway-fast-v0.
total_frames: 5000
frames_per_batch: 50
init_random_frames: 500
updates_per_batch: 50     # one optimisation step per collected frame
