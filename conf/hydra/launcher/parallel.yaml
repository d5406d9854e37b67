# @package hydra
# Parallel jobs on the local cores with hydra-joblib-launcher (loky worker processes):
#   ssprog -m hydra/launcher=parallel seed=0,1,2,3        (hydra.launcher.n_jobs=4 for more)
# (`hydra/launcher=joblib` is the plugin's stock config: n_jobs=-1, torch threads unset.)
# Two workers with one torch thread each; workers are reused, every job resets its seed,
# torch threads and MLflow run (ssprog.pipeline.reset_global_state).
launcher:
  _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
  n_jobs: 2
  backend: null
  prefer: processes
  require: null
  verbose: 0
  timeout: null
  pre_dispatch: 2*n_jobs
  batch_size: auto
  temp_folder: null
  max_nbytes: null
  mmap_mode: r
job:
  env_set:
    SSPROG_TORCH_THREADS: "1"
