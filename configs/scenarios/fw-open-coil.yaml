# Fault injection (firmware_sim): the clutch coil is disconnected from 0.3 s to 0.6 s. The coil current
# collapses to 0 (ClutchFb i_clutch), the clutch driver latches OPEN_COIL 20 ms later
# (drivers.clutch.open_coil_time); a reset is refused until the coil is connected again.
name: fw-open-coil
duration: 1.0
reference:
  steps: [[0.05, 30.0]]
load: 0.2
faults:
  - {kind: open_coil, start: 0.3, end: 0.6}
