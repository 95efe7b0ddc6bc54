# @package _global_
# Issue #21: `shielded_attention_idm_gap1_exp8` whose shield also counts a car level with the ego
# (centres within 8 m along the road) for the lanes beside its own: the traffic's MOBIL decides
# in the same step as the ego, so such a car can change into the ego's target lane before it has
# moved sideways at all, which `merge_lookahead` (its lateral speed) cannot see. The one crash of
# the exp8 agents on the selection seeds (seed 3 on 2,000,060) was that: the ego left lane 3 for
# lane 2 as a car 1.8 m ahead in lane 1 did.
defaults:
  - shielded_attention_idm_gap1_exp8

experiment_name: shielded_attention_idm_gap1_exp8_alongside
shield:
  merge_alongside: 8.0
