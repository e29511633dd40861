# Tuning set (hil tune, docs/tuning.md; disjoint from the experiments): speed held at 35 rad/s through a
# short overload (8 N m, beyond the paper-viscous motor's 7.2 N m, for 0.3 s) and a load step after it.
name: train-overload
duration: 2.5                       # s
initial: {w_m: 35.0, w_f: 35.0}
reference: 35.0                     # rad/s
load:                               # N m
  table: [[0.0, 0.8], [0.5, 0.8], [0.55, 8.0], [0.85, 8.0], [0.9, 2.0], [2.5, 2.0]]
