# Tuning set (hil tune, docs/tuning.md; disjoint from the experiments): a multisine speed reference about
# 35 rad/s with a band-limited random load (another seed and band than exp1's).
name: train-multisine
duration: 6.0                       # s
initial: {w_m: 35.0, w_f: 35.0}
reference:                          # rad/s
  sum:
    - 35.0
    - sine: {amplitude: 7.0, frequency_hz: 0.4}
    - sine: {amplitude: 2.5, frequency_hz: 1.3, phase: 1.0}
load:                               # N m
  sum:
    - 1.0
    - noise: {std: 0.4, cutoff_hz: 2.0, seed: 11}
