# DMD with control (the paper's baseline): x+ = A x + B u by least squares, identity lifting.
defaults:
  - dmdc_schema
  - _self_

_target_: ssprog.models.dmdc.DMDc
n_states: ???
n_inputs: ???
affine: false
rank: null
two_stage: false
