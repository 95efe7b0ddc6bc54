# highway-fast-v0: highway-env's faster variant (5 Hz simulation, 3 lanes, 20 vehicles, 30 s).
defaults:
  - highway
  - _self_

id: highway-fast-v0
lanes_count: 3
vehicles_count: 20
duration: 30
simulation_frequency: 5
