# The Figures 3-5 run for current-driven clutches (mr, friction): constant motor torque from rest,
# the coil current engaged then weakened, a load step. Same timing as fig3-5.yaml.
name: fig3-5-current
duration: 6.0
open_loop:
  motor_torque: 1.0           # N m
  clutch_current:             # A: weak -> engaged (1.0-1.5 s) -> weakened (3.5-4.0 s)
    table: [[0.0, 0.12], [1.0, 0.12], [1.5, 0.6], [3.5, 0.6], [4.0, 0.25]]
load:
  steps: [[0.0, 0.1], [4.5, 0.8]]
