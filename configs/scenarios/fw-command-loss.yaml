# Fault injection (firmware_sim): the controller's DriveCmd frames are lost for 200 ms from 0.4 s,
# as if the controller had died. The drives must protect themselves: the motor driver latches
# CMD_TIMEOUT after drivers.motor.watchdog_timeout (100 ms) and stops the torque, the clutch driver
# after its own 100 ms with its safe reaction; both stay in FAULT until a FAULT_RESET once commands flow.
name: fw-command-loss
duration: 1.0
initial: {w_m: 30.0, w_f: 30.0}
reference: 30.0
load: 0.2
faults:
  - {kind: drop, message: DriveCmd, start: 0.4, end: 0.6}
