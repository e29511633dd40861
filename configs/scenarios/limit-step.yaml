# Closed loop, limit regime: a large speed step (the motor reaches its power limit) and a load step
# that is more than the motor can hold against the slipping clutch for long.
name: limit-step
duration: 1.0
reference:
  steps: [[0.02, 120.0]]     # rad/s
load:
  steps: [[0.0, 0.0], [0.5, 3.0]]
