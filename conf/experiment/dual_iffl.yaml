# @package _global_
# The many-inputs benchmark (benchmarks/many_inputs.md): two IFFLs sharing a reporter, four
# inducers (system=dual_iffl), maximise the reporter x8. With m = 4 the multistart and the true
# optimum use scrambled Sobol designs (program.starts / program.verify.design: auto). Add
# system=dual_iffl3 or system=dual_iffl2 for the same circuit with u3 / u2 and u3 held.
defaults:
  - override /system: dual_iffl

program:
  target: x8
