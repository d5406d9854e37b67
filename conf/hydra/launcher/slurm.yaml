# @package hydra
# One SLURM job per sweep point (hydra-submitit-launcher), e.g.
#   ssprog -m hydra/launcher=slurm hydra.launcher.partition=cpu seed=0,1,2,3
# Set MLFLOW_TRACKING_URI (or tracking.tracking_uri) to a store every node can reach:
# an `mlflow server` URL, or a sqlite file on a shared filesystem.
defaults:
  - submitit_slurm@launcher
launcher:
  timeout_min: 120
  cpus_per_task: 2
  mem_gb: 8
  nodes: 1
  tasks_per_node: 1
  array_parallelism: 64
  signal_delay_s: 120
job:
  env_set:
    SSPROG_TORCH_THREADS: "2"  # = cpus_per_task
