defaults:
  - adamw_schema
  - _self_

_target_: torch.optim.AdamW
_partial_: true
lr: 3e-3
weight_decay: 1e-4
