defaults:
  - env: highway_fast
  - reward: adaptive
  - _self_

seed: 0
