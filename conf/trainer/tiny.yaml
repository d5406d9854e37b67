# A few epochs, for tests and smoke runs.
defaults:
  - default
  - _self_

max_epochs: 3
enable_progress_bar: false
early_stopping_patience: null
