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
  - optional experiment: null
  - _self_

seed: 0
torch_threads: null
