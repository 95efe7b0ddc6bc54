# @package _global_
# Issue #21: `shielded_attention` with `shielded_bold`'s shield (TTC 2 s, headway 0.3 s, front and
# rear, instead of 3 s and 0.5 s): the MLP agent did not use the shorter gaps to pass; the
# attention network, which sees the vehicles around it one by one, might.
defaults:
  - shielded_attention

experiment_name: shielded_attention_bold
shield:
  min_front_ttc: 2.0
  min_front_headway: 0.3
  min_rear_ttc: 2.0
  min_rear_headway: 0.3
