# python train.py                       -> the full SafeLane model, short default budget
# python train.py reward=adaptive replay=prioritized
# python train.py -m experiment=baseline,full,no_adaptive,no_per,single_objective seed=0,1,2
defaults:
  - env: highway_fast
  - reward: adaptive
  - replay: prioritized
  - agent: dqn
  - logger: csv
  - budget: default
  - metrics: default
  - shield: none
  - _self_
  - experiment: null

experiment_name: full  # set by the experiment presets; names runs and reports
seed: 0
progress_bar: true
threads: 1            # torch's intra-op threads for this job, set before torch works: the env step is
                      # single-threaded and a 256x256 MLP on a batch of 64 gains little from more, while
                      # two jobs with default threads on 2 cores slow each other ~10x (0: torch's default)
resume: true          # rerun in the same run directory (hydra.run.dir=...) to continue from its last checkpoint

greedy_eval:            # greedy episodes during and after training (evaluate.py is the real test)
  interval_frames: 1000
  episodes: 5
  seed_offset: 100000   # eval env seed = seed + offset: never a training seed

checkpoint:
  interval_frames: 1000
  keep: 3               # the last K checkpoints are kept

hydra:
  run:
    dir: outputs/${experiment_name}/seed${seed}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${experiment_name}/seed${seed}
  job:
    chdir: false
