# Closed loop: hold 30 rad/s (starting there, the gear rigid) and reject a load step of 1 N m at 0.2 s.
name: load-step
duration: 0.8
initial: {w_m: 30.0, w_f: 30.0}
reference: 30.0
load:
  steps: [[0.0, 0.0], [0.2, 1.0]]
