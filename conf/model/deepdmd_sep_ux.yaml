# deepDMD with the bilinear mixed term K_xu M_u(u) psi_x (the paper's sep_ux form): the same as
# `model.mixed=sep_ux` on the default model, whose defaults then put u itself in the products
# (mixed_inputs = n_inputs) and switch on the rho(A(u)) penalty (stability_weight 10). For the
# training settings measured on the IFFL use `experiment=sep_ux`.
defaults:
  - deepdmd
  - _self_

mixed: sep_ux
