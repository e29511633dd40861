# Tuning set (hil tune, docs/tuning.md; disjoint from the experiments exp1-6, load-pulses, fig*): a speed
# profile of ramps and plateaus (other rates and levels than exp5's) with load steps between them.
name: train-profile
duration: 6.0                       # s
initial: {w_m: 20.0, w_f: 20.0}
reference:                          # rad/s
  table: [[0.0, 20.0], [0.5, 20.0], [1.3, 50.0], [2.6, 50.0], [3.2, 28.0], [4.4, 28.0], [5.0, 45.0], [6.0, 45.0]]
load:                               # N m
  steps: [[0.0, 0.3], [1.9, 1.8], [3.8, 0.8], [5.4, 2.2]]
