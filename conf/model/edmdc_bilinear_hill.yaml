# Bilinear EDMDc with saturating Hill observables K / (K + x_i) for K on a half-decade grid
# 0.1..10 (physical units) in psi_x, degree-4 monomials in u, u itself in the products
# (mixed_inputs = 2), Tikhonov 0.01 on Kx, Ku and 0.1 on Kxu. Chosen on non-test data only
# (5-fold cross-validation, experiments/baselines/selection.py, family "bilinear_hill"). The
# grid contains K = 1, the IFFL's Kd1..Kd3, and the form of its repression terms: this is not
# a blind test of a dictionary.
defaults:
  - edmdc
  - _self_

x_observables:
  - kind: hill
    K: [0.1, 0.316, 1.0, 3.16, 10.0]
    hill: 1.0
    form: repressing
u_observables:
  - kind: monomials
    degree: 4
mixed: sep_ux
mixed_inputs: ${.n_inputs}
alpha: 0.01
alpha_mixed: 0.1
