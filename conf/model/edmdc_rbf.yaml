# EDMDc: degree-2 monomials plus 5 Gaussian RBFs (k-means centres) in x, degree-4 monomials in u.
defaults:
  - edmdc
  - _self_

x_observables:
  - kind: monomials
    degree: 2
  - kind: rbf
    rbf: gaussian
    n_centres: 5
    centres: kmeans
    width: 2.0
    seed: 0
