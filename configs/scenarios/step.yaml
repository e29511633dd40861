# Closed loop: a speed step from rest, no load (tracking of a step).
name: step
duration: 1.0
reference:
  steps: [[0.05, 30.0]]      # rad/s from t = 0.05 s
load: 0.0
