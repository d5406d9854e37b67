# A system read from an SBML (.xml / .sbml) or Antimony (.ant) model file (see docs/sbml.md).
# The defaults below are the shipped example examples/models/iffl.xml (the paper's IFFL, the
# same equations as system=iffl); set path, inputs and the input box for your own model.
defaults:
  - sbml_schema
  - _self_

_target_: ssprog.systems.sbml.SBMLSystem
# the model file; a relative path is read from the directory the job is started in
path: examples/models/iffl.xml
# ids of global parameters or boundary species held constant: the inducers
inputs: [u0, u1]
input_low: [0.0, 0.0]
input_high: [10.0, 10.0]
# how the data generators draw input values: linear | log (inducers spanning decades; needs
# input_low > 0)
input_scale: linear
# floating species that are the state, in this order (null: all, in model order); a floating
# species left out is held at its initial value
states: null
# ids reported alongside the states (species, parameters, rule variables, reaction rates)
outputs: null
# overrides of the model's global parameters, e.g. {k0: 2.0} (empty: the model's values)
params: {}
dt: 0.2
# initial state (null: the model's initial concentrations)
x0: null
# plausible [low, high] per state (null: unbounded)
state_bounds: null
# how the data are simulated: rk4 (the translated rhs, batched; the default) | bdf | radau
# (scipy, on the translated rhs) | cvode (libroadrunner, one trajectory at a time; events).
# Steady states (verification) always use the translated rhs. Measured: benchmarks/README.md
integrator: rk4
