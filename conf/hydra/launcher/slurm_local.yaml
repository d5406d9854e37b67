# @package hydra
# The SLURM launcher's code path on this machine: submitit's local executor runs every job
# as a separate process (used by the tests; no cluster needed).
defaults:
  - submitit_local@launcher
launcher:
  timeout_min: 30
  cpus_per_task: 1
job:
  env_set:
    SSPROG_TORCH_THREADS: "1"
