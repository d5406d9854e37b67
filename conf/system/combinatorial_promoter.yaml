# The paper's combinatorial promoter (11 species, activator inducer u0, repressor inducer u1),
# rate constants as the authors published them for this network.
# CORRECTION: the paper prints dx10 = k8f x9 - delta x9^2, which does not depend on x10, so x10
# (and, through the +0.2 x10 term, the repressor x1) grows without bound and there is no
# equilibrium. This default uses the minimal correction dx10 = k8f x9 - delta x10 (first-order
# decay of the product). The literal printed form is `system=combinatorial_promoter_printed`.
# Conserved totals (activator x0+x2+x5+x7+x9, RNAP x8+x9, DNA x4+x5+x6+x7+x9) make equilibria
# hyperbolic only on each conservation class; steady states are solved on the class of x0.
defaults:
  - system_schema
  - _self_

_target_: ssprog.systems.combinatorial_promoter.CombinatorialPromoter
params:
  k1f: 0.01
  k1r: 0.09
  k2f: 0.005
  k2r: 0.2
  k3f: 0.55
  k3r: 0.1
  k4f: 0.184
  k4r: 0.002
  k5f: 0.092
  k5r: 0.25
  k6f: 0.82
  k6r: 0.15
  k7f: 0.85
  k7r: 0.1
  k8f: 0.1
  delta: 0.1
input_low: [0.01, 0.01]
input_high: [1.0, 1.0]
# Sample step 25 time units: the slowest mode on the class (repressor build-up) has time
# constants from ~250 (u = (1, 1)) to ~2e4 (u = (0.01, 0.01)) time units; 1000 samples span
# 25000 time units, so the ramp-input data spend most of their samples at rest and the slow
# modes are 0.9-0.999 per step instead of 0.98-0.9998 (dt = 5; see experiments/paper/README.md
# for the measured comparison).
dt: 25.0
# RK4 stability: the fastest class eigenvalue reaches ~-29 (x1 ~ 150), so h <= 0.1 (50 per dt).
max_step: 0.1
# free activator, repressor, promoter DNA and RNAP at 1, all complexes and product at 0
x0: [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
