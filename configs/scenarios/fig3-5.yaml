# The paper's open-loop run behind its Figures 3-5: acceleration by a constant motor torque from rest,
# the clutch coupling c(t) engaged then weakened, and a stepwise increase of the load.
# For the viscous clutch (c drives T_c = c s directly); fig3-5-current.yaml is the same run for the
# current-driven mr and friction clutches.
name: fig3-5
duration: 6.0                 # s, zero initial conditions
open_loop:
  motor_torque: 1.0           # N m, constant: the acceleration stage
  coupling:                   # N m s/rad: weak -> engaged (1.0-1.5 s) -> weakened (3.5-4.0 s)
    table: [[0.0, 0.05], [1.0, 0.05], [1.5, 1.5], [3.5, 1.5], [4.0, 0.4]]
load:                         # N m on the output
  steps: [[0.0, 0.1], [4.5, 0.8]]
