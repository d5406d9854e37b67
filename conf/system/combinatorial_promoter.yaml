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
# sample step long enough for the slow repressor mode; measured: see experiments/paper/README.md
dt: 25.0
# RK4 step limit for the stiff class modes; measured: see experiments/paper/README.md
max_step: 0.1
# free activator, repressor, promoter DNA and RNAP at 1, all complexes and product at 0
x0: [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
# plausible [low, high] per state (null: unbounded), e.g. [[0, 10], [0, null], ...]: a
# predicted steady state outside is flagged in programming.json and the summary
state_bounds: null
# how the data generators simulate: rk4 (fixed steps of at most max_step) | bdf | radau
# (scipy's adaptive implicit methods, for stiff systems). bdf: the preset's data in ~3 s
# against ~280 s with rk4, 6.7e-8 apart; measured: see benchmarks/README.md
integrator: bdf
# how the verification finds true steady states: simulate (RK4 until at rest) | root
# (settle_time of simulation with the integrator, then Newton on f(x, u) = 0, taken where the
# root attracts and the trajectory heads to it; see benchmarks/README.md); settle_time null: 10 dt
steady_state: root
settle_time: null
