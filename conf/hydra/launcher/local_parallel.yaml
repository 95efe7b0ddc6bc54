# Local parallel runs through joblib: python train.py -m hydra/launcher=local_parallel ...
defaults:
  - joblib

n_jobs: 2   # one run per core; each run uses one process
