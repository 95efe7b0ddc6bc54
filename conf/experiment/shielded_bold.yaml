# @package _global_
# Issue #21, a fourth candidate: `shielded` with a shield that allows shorter gaps (TTC 2 s instead
# of 3 s, headway 0.3 s instead of 0.5 s, front and rear): the default thresholds mask gaps that
# are safe for an ego faster than the traffic, so it can overtake less often.
defaults:
  - shielded

experiment_name: shielded_bold
shield:
  min_front_ttc: 2.0
  min_front_headway: 0.3
  min_rear_ttc: 2.0
  min_rear_headway: 0.3
