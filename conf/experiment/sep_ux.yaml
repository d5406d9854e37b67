# @package _global_
# Bilinear deepDMD (model.mixed=sep_ux: psi_x+ = (Kx + sum_j u_j K_j) psi_x + Ku psi_u(u)) on
# the default IFFL, with the training settings measured in experiments/mixed_terms/README.md:
# smaller batches (4x the updates per epoch), a gentler step and a 5-step loss horizon reach
# a lower 99-step error within the same wall-clock budget than the additive defaults.
#   ssprog experiment=sep_ux                         (140 epochs: 100-130 s of training on
#                                                     one core, by the load on the other)
#   ssprog experiment=sep_ux trainer.max_epochs=350  (250-330 s)
model:
  mixed: sep_ux
  horizon: 5
dataset:
  batch_size: 32
optimizer:
  lr: 3e-3
trainer:
  max_epochs: 140
  early_stopping_patience: null  # the cosine schedule runs to its end; best-val weights kept
