defaults:
  - adam_schema
  - _self_

_target_: torch.optim.Adam
_partial_: true
lr: 1e-2
weight_decay: 0.0
