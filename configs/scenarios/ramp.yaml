# Closed loop: a speed ramp 0 -> 60 rad/s over 1 s from rest, then held, with a light load.
name: ramp
duration: 1.5
reference:
  table: [[0.1, 0.0], [1.1, 60.0]]   # 60 rad/s^2 between 0.1 s and 1.1 s
load: 0.2
