# ssprog default job: IFFL, additive deepDMD, maximise the steady state of x3.
defaults:
  - config_schema
  - system: iffl
  - dataset: step_inputs
  - model: deepdmd
  - optimizer: adam
  - scheduler: cosine
  - trainer: default
  - program: maximize
  - tracking: sqlite
  - _self_  # before the presets: an experiment may also set seed or torch_threads
  - experiment: null
  - search: null  # ssprog-search only: an Optuna search space from conf/search/
  - loop: null  # ssprog-loop only (it selects loop=default): the design-test-learn loop

seed: 0
# torch threads per job (null: torch's default); measured: see benchmarks/README.md
# SSPROG_TORCH_THREADS overrides it (the joblib launcher sets 1).
torch_threads: ${oc.env:SSPROG_TORCH_THREADS,1}
# sweeps (ssprog -m ...): the metric naming the best child in the report (null: regret where
# the jobs verified u*, else test_multistep_rel_err)
report:
  metric: null
  direction: minimize

hydra:
  callbacks:
    # multirun: one MLflow parent run, every job a nested child, report at the end (best
    # child by report.metric); jobs that differ only in program.* (tracking.*, report.*) keys
    # share one fit (++hydra.callbacks.sweep_tracking.reuse_models=false: every job trains)
    sweep_tracking:
      _target_: ssprog.sweeps.callback.SweepTracking
