# @package _global_
# Issue #21: `shielded_attention_idm_gap08_exp8_alongside_closing12` with the closing check reaching
# 20 m (`shield.merge_closing`). The closing12 agents' early crashes on selection seeds (2,000,760,
# 2,001,075) were a car two lanes over braking and changing into the ego's target lane 13.9-15.8 m
# ahead, closing at ~9 m/s. Screened post hoc on the closing12 agents' weights (session 26): 0
# crashes in 10,000 selection episodes (2,000,500-2,002,499) against 7, at 23.31-23.32 m/s against
# 23.31-23.35. Trained (session 27): no crash in the 1,000 headline episodes, 23.45 m/s, 31.47;
# its seed 4 is the shipped agent (agents/shielded_attention_idm_gap08_exp8_alongside_closing20.pt).
defaults:
  - shielded_attention_idm_gap08_exp8_alongside_closing12

experiment_name: shielded_attention_idm_gap08_exp8_alongside_closing20
shield:
  merge_closing: 20.0
