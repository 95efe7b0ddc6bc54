# Move a sweep to a SLURM cluster: python train.py -m hydra/launcher=slurm experiment=... seed=...
# (pip install -e ".[cluster]"). Every run is one SLURM job of an array.
defaults:
  - submitit_slurm

timeout_min: 720
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
partition: null        # set to your cluster's partition
array_parallelism: 64  # at most this many runs at once
