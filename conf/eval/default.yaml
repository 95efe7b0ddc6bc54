# What every agent is driven on, greedily: the named scenarios (stock highway-env traffic) and the
# grid (density x lane count on the agent's training env). Episode i of every scenario and cell is
# seeded with seed_base + i, for every agent.
scenarios:                       # each fixes the env id and its traffic (all of these keys); the
                                 # agent keeps its own action set, observation and features
  highway-v0:                    # stock highway-env's highway-v0 defaults
    id: highway-v0
    lanes_count: 4
    vehicles_count: 50
    vehicles_density: 1.0
    duration: 40                 # [s]
    policy_frequency: 1          # [Hz]
    simulation_frequency: 15     # [Hz]
  highway-fast-v0:               # stock highway-env's highway-fast-v0 defaults
    id: highway-fast-v0
    lanes_count: 3
    vehicles_count: 20
    vehicles_density: 1.0
    duration: 30
    policy_frequency: 1
    simulation_frequency: 5
headline: highway-v0             # the scenario of the report's and evaluate.py's first table (null: none)
episodes_per_scenario: 30
densities: [0.5, 1.0, 1.5, 2.0]  # env.vehicles_density; vehicles_count scales with it from the
                                 # training env's count (count x density / training density)
lanes: [3, 4]                    # env.lanes_count
episodes_per_cell: 10
seed_base: 1000000               # evaluation seeds: seed_base .. seed_base + max(episodes) - 1;
                                 # must be disjoint from every agent's training seeds (checked)
max_steps: 10000                 # rollout cap (highway-env truncates at env.duration long before)
env_overrides:                   # applied to every agent's training env config, before what a
                                 # scenario or grid cell fixes (e.g. duration: 20 shortens grid cells)
  fast_sim: true                 # the accelerated, bit-identical simulation (false: stock highway-env)
features:                        # SafetyFeatures settings for every agent's metrics (TTC, headway,
                                 # their counts and min TTC), whatever its own env.features
  perception_range: 100.0        # [m] gap reported when there is no vehicle
  ttc_horizon: 10.0              # [s] cap of time-to-collision
  headway_horizon: 10.0          # [s] cap of time headway
rule_policies: [keep_lane, mobil, idm_mobil]  # rule-based baselines (no training): always keep
                                 # lane; MOBIL lane changes at held speed; highway-env's IDM + MOBIL
                                 # driving the ego (the reference driver, which can brake)
report:
  confidence: 0.95
  bootstrap_resamples: 2000
  bootstrap_seed: 0              # the bootstrap's own RNG: reports are reproducible
  block_episodes: 100            # Table 1 analogue: training episodes per block
  curve_bins: 20                 # learning curves: frame bins shared by a group's seeds
  infeasible_above: 0.1          # flag cells where rule_idm_mobil's collision rate is above this
