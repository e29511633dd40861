# Open-loop run for the friction-plate clutch that stays inside the motor's speed range (speed_max,
# the DBC's +-655 rad/s), with every stick-slip transition: slip from rest, lock-up at 0.62 s, breakaway
# when the coil is weakened and the torque cut (about 4.0 s), lock-up again under the load step.
# Used by tests/test_firmware_lockstep.py (CAN path against `hil simulate`). fig3-5-current.yaml on
# friction-plate races the rotor to about 1500 rad/s: simulate has no driver speed limit, a drive does.
name: fw-open-loop-friction
duration: 6.0
open_loop:
  motor_torque:
    steps: [[0.0, 1.0], [3.8, 0.2]]   # N m
  clutch_current:                    # A
    table: [[0.0, 0.25], [1.0, 0.25], [1.5, 0.6], [3.5, 0.6], [4.0, 0.05]]
load:
  steps: [[0.0, 0.1], [4.5, 0.8]]    # N m
