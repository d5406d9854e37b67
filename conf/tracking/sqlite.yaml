# Local MLflow store: sqlite:///<cwd>/mlflow.db, artifacts in <cwd>/mlartifacts
# (MLFLOW_TRACKING_URI, when set, wins over the default).
defaults:
  - tracking_schema
  - _self_

tracking_uri: null
artifact_location: null
experiment_name: ssprog
run_name: null
# a sweep (ssprog.sweeps) nests its jobs under its parent run through this variable
parent_run_id: ${oc.env:SSPROG_PARENT_RUN_ID,null}
log_model: true
# copy the last checkpoint into the run every N epochs, so that even a SIGKILL or an
# out-of-memory kill leaves one to resume from (0: only when training ends)
checkpoint_every_n_epochs: 1
# false: no figures are drawn or logged (large sweeps: drawing is much of a small job's time);
# every number, table and file other than the PNGs is the same
figures: true
