# Bilinear EDMDc (sep_ux) with the generic dictionary of lowest cross-validated error:
# psi_x = [x; univariate powers x_i^2..x_i^4],
# psi_u = [u; monomials of degree 2-4; 1]; only u itself enters the products u_j * psi_x_i
# (mixed_inputs = 2), so the steady state solves (I - Kx - sum_j u_j Kxu_j) psi = Ku psi_u.
# Tikhonov 0.001 on Kx, Ku and 1 on Kxu. Chosen on non-test data only (5-fold
# cross-validation, experiments/baselines/selection.py, family "bilinear"). Its steady state
# is poor near the edges of the input box: programming x3 with it is far off (see README).
defaults:
  - edmdc
  - _self_

x_observables:
  - kind: monomials
    degree: 4
    interactions: false
u_observables:
  - kind: monomials
    degree: 4
mixed: sep_ux
mixed_inputs: ${.n_inputs}
alpha: 0.001
alpha_mixed: 1.0
