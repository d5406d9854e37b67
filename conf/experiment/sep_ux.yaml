# @package _global_
# Bilinear deepDMD (model.mixed=sep_ux: psi_x+ = (Kx + sum_j u_j K_j) psi_x + Ku psi_u(u)) on
# the default IFFL with its own training settings (smaller batches, a gentler step, a 5-step
# loss horizon); measured: see experiments/mixed_terms/README.md
#   ssprog experiment=sep_ux
#   ssprog experiment=sep_ux trainer.max_epochs=350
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
