# python evaluate.py checkpoint=outputs/full/seed0/<time>/checkpoints/checkpoint_5000.pt
# python evaluate.py sweep_dir=multirun/<time>            # every run of a training sweep
# python evaluate.py sweep_dir=multirun/<time> eval=smoke  # a tiny grid (tests)
# python evaluate.py sweep_dir=multirun/<time> video=2     # and 2 MP4s per agent (headline scenario)
# python evaluate.py 'peers=[outputs/peers/sb3_dqn/seed0/model.zip]'  # the SB3 peer (benchmarks/peer_sb3.py)
# python evaluate.py sweep_dir=multirun/<time> shield@rule_shield=ttc  # and shielded rule baselines
defaults:
  - eval: default
  - metrics: default      # the same safety-count thresholds for every agent (conf/metrics/)
  - shield@rule_shield: none  # shield@rule_shield=ttc: the rule baselines that act through the
                          # env's actions (keep_lane, mobil) also run under this action shield,
                          # as rule_<policy>+shield rows (thresholds: rule_shield.min_front_ttc=...)
  - _self_

checkpoint: null          # one checkpoint_<frames>.pt ...
sweep_dir: null           # ... or a training sweep: the latest checkpoint of every run below it
peers: []                 # and/or peers trained outside SafeLane: model.zip files written by
                          # benchmarks/peer_sb3.py (highway-env's SB3 DQN recipe; needs
                          # pip install -e ".[peers]")
peers_trusted: false      # false: a peer's model.zip is loaded without unpickling anything (its
                          # pickled entries are rebuilt from peer.json; any other is refused);
                          # true: SB3's own DQN.load, which runs the file's pickled code (only
                          # for files you trust)
output_dir: ${hydra:runtime.output_dir}  # episodes.csv, report.md and the plots go here
include_rule_based: true  # also evaluate the rule-based baselines of eval.rule_policies
workers: auto             # run the agents' batches of episodes in this many processes, one core
                          # each, the largest batches first (the episodes are the same); forked
                          # from evaluate.py, they start in milliseconds; auto: one per CPU core
                          # when every agent has >= 50 episodes, else 1
batch_envs: 32            # run up to this many episodes at once, as a batched env whose roads step
                          # as one array program; cells whose envs differ only in their traffic (a
                          # grid column's densities) share batches (the rows are the same; 1: one
                          # episode at a time)
video: 0                  # record the first N headline-scenario episodes of each agent as MP4
                          # (videos/ in the output; needs pip install -e ".[video]")

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S.%f}  # microseconds: two evaluations never share one
  job:
    chdir: false
