# @package _global_
# The full model at test size: a few seconds on highway-fast-v0 with light traffic.
defaults:
  - full
  - override /budget: smoke

experiment_name: smoke
progress_bar: false
replay:
  capacity: 1000
env:
  vehicles_count: 10
  duration: 10
greedy_eval:
  interval_frames: 40
  episodes: 1
checkpoint:
  interval_frames: 40
