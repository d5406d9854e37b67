# deepDMD with the bilinear mixed term K_xu M_u(u) psi_x (the paper's sep_ux form), with the
# settings measured on the default IFFL in experiments/mixed_terms/README.md.
defaults:
  - deepdmd
  - _self_

mixed: sep_ux
mixed_inputs: ${.n_inputs}  # M_u(u) built from u itself: the IFFL's mixed terms are linear in u
horizon: 20
stability_weight: 10.0  # keep rho(A(u)) <= 0.98 at the training inputs and their box corners
