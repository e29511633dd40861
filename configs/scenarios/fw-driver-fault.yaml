# Fault injection (firmware_sim): the motor driver detects an overcurrent from 0.3 s to 0.5 s and
# latches it. The controller sees MotorFb motor_state FAULT / motor_fault OVERCURRENT; a FAULT_RESET
# before 0.5 s is refused by the driver, one after it returns the driver to DISABLED.
name: fw-driver-fault
duration: 1.0
initial: {w_m: 30.0, w_f: 30.0}
reference: 30.0
load: 0.2
faults:
  - {kind: driver_fault, node: MotorDriver, fault: OVERCURRENT, start: 0.3, end: 0.5}
