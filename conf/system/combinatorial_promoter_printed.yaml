# The combinatorial promoter exactly as printed in the paper: dx10 = k8f x9 - delta x9^2.
# dx10 does not depend on x10, so x10 and the repressor x1 grow without bound: there is no
# equilibrium, and a job on this system ends FAILED with "no steady state reached".
defaults:
  - combinatorial_promoter
  - _self_

_target_: ssprog.systems.combinatorial_promoter.CombinatorialPromoterPrinted
