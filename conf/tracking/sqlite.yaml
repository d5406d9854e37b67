# Local MLflow store: sqlite:///<cwd>/mlflow.db, artifacts in <cwd>/mlartifacts
# (MLFLOW_TRACKING_URI, when set, wins over the default).
defaults:
  - tracking_schema
  - _self_

tracking_uri: null
artifact_location: null
experiment_name: ssprog
run_name: null
log_model: true
