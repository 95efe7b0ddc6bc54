# @package _global_
# Issue #21: `shielded_attention` trained on the single-objective reward (progress and collision
# only): the static reward's comfort, fuel and headway terms charge every lane change and every
# speed change, the two things an overtake is made of; the shield stays as the safety layer.
defaults:
  - shielded_attention
  - override /reward: single_objective

experiment_name: shielded_attention_single
