# Fault injection (firmware_sim): the flywheel encoder sticks at 0.4 s (count frozen, status OK: a
# silent failure). Only a plausibility check can see it: w_o against a*w_m + b*w_f (Willis).
name: fw-stuck-encoder
duration: 1.0
initial: {w_m: 30.0, w_f: 30.0}
reference: 30.0
load: 0.2
faults:
  - {kind: stick_encoder, channel: w_f, start: 0.4}
