# Fault injection (firmware_sim): the motor driver's feedback is lost on the bus from 0.5 s on.
# Holding 30 rad/s under a light load; the controller must see MotorFb go stale within its configured
# cycles and stop (torque command to zero, clutch to its safe state). MotorFb's alive counter keeps
# counting, so if frames come back the receiver sees the gap.
name: fw-lost-feedback
duration: 1.0
initial: {w_m: 30.0, w_f: 30.0}
reference: 30.0
load: 0.2
faults:
  - {kind: drop, message: MotorFb, start: 0.5}
