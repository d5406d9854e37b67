# The design-test-learn loop (`ssprog-loop`, which selects this group): round 0 trains an
# ensemble on `initial_trajectories` of the dataset generator; every round adds 1 + `explore`
# experiments (the true system from system.x0 at a constant input) and trains again, until the
# members' relative interval width at u* is below `tol` or `max_rounds` rounds ran.
#   ssprog-loop model.ensemble=5 program.robust=lcb loop.strategy=program loop.explore=1
defaults:
  - loop_schema
  - _self_

initial_trajectories: 10
max_rounds: 5
tol: 0.01
explore: 1
explore_radius: 0.1  # candidates within this fraction of each input's range of u* (1: the box)
strategy: program  # program | random | sobol (baselines: same count, random / Sobol inputs)
n_candidates: 256
# each experiment runs experiment_segments x n_steps samples (e.g. until a slow circuit
# settles), recorded as that many consecutive trajectories of the generator's n_steps samples
experiment_segments: 1
next: null  # measured data: write the next design to this CSV and stop
n_val: 5
n_test: 20
resume: null
