# The evaluation grid: every agent is driven on every cell (density x lane count) for
# episodes_per_cell episodes, episode i of every cell seeded with seed_base + i.
densities: [0.5, 1.0, 1.5, 2.0]  # env.vehicles_density; vehicles_count scales with it from the
                                 # training env's count (count x density / training density)
lanes: [3, 4]                    # env.lanes_count
episodes_per_cell: 10
seed_base: 1000000               # evaluation seeds: seed_base .. seed_base + episodes_per_cell - 1;
                                 # must be disjoint from every agent's training seeds (checked)
max_steps: 10000                 # rollout cap (highway-env truncates at env.duration long before)
env_overrides:                   # applied to every agent's training env config (e.g. duration: 20)
  fast_sim: true                 # the accelerated, bit-identical simulation (false: stock highway-env)
rule_policies: [keep_lane, mobil]  # rule-based baselines (no training): always keep lane; IDM/MOBIL
report:
  confidence: 0.95
  bootstrap_resamples: 2000
  bootstrap_seed: 0              # the bootstrap's own RNG: reports are reproducible
  block_episodes: 100            # Table 1 analogue: training episodes per block
  curve_bins: 20                 # learning curves: frame bins shared by a group's seeds
