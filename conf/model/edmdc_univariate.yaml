# Additive EDMDc: univariate squares z_i^2 plus 10 Gaussian RBFs (k-means centres, width 3) in
# x, degree-4 monomials in u, Tikhonov alpha = 1. Chosen on non-test data only (5-fold
# cross-validation, experiments/baselines/selection.py, family "additive"; see its README).
defaults:
  - edmdc
  - _self_

x_observables:
  - kind: monomials
    degree: 2
    interactions: false
  - kind: rbf
    rbf: gaussian
    n_centres: 10
    centres: kmeans
    width: 3.0
    seed: 0
alpha: 1.0
