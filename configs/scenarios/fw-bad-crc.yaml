# Fault injection (firmware_sim): every second EncoderFb frame carries a wrong E2E CRC for 100 ms, then
# the encoder's counter freezes for 50 ms. A frame that fails its check must never be used; counting
# the failures against the E2E threshold must trip the controller.
name: fw-bad-crc
duration: 1.0
initial: {w_m: 30.0, w_f: 30.0}
reference: 30.0
load: 0.2
faults:
  - {kind: corrupt_crc, message: EncoderFb, every: 2, start: 0.3, end: 0.4}
  - {kind: freeze_counter, message: EncoderFb, start: 0.6, end: 0.65}
