# The paper's scale: 5,000 episodes of highway-v0 (about 200k steps).
total_frames: 200000
frames_per_batch: 100
init_random_frames: 1000
updates_per_batch: 100
