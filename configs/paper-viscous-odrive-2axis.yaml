# The paper-viscous pair (configs/paper-viscous.yaml: the same physics, gains and tuning marks) with a two-axis
# ODrive: axis 0 is the motor drive (as configs/paper-viscous-odrive.yaml), axis 1 drives nothing and reads the
# output shaft's encoder: w_o comes from it (drivers.encoder_drive, docs/drives.md, "An encoder drive"); the
# encoder node still gives w_f, the clutch driver stays the lab's own drive.dbc board. Only drivers: differs.
# The bus at 1 kHz, 1 Mbit/s: the second axis' Get_Encoder_Estimates every cycle (13.5 %) fits the 70 % held
# for a bus with a bought drive's cyclic protocol only with both heartbeats and the torque report at 20 ms
# (69.8 %, `hil check-config`; the one-axis config's 1 ms heartbeat and 10 ms torques: 83.3 %). That slower
# heartbeat costs three of the paper's 39 verdicts against the one-axis config (docs/drives.md, "An encoder drive").
name: paper-viscous-odrive-2axis

gear:
  z_sun: 24          # compact planetary stage, module 1: a = 24/96 = 0.25, b = 0.75
  z_ring: 72         # planet teeth (72 - 24)/2 = 24
  efficiency: 0.97   # one well-lubricated planetary mesh (paper: industrial medium accuracy class)

inertia:             # kg m^2
  motor: 1.5e-4      # rotor 1.3e-4 (750 W, 3000 rpm servo class, 1.3 kg cm^2) + sun gear 0.2e-4
  flywheel: 1.5e-2   # steel disc 200 mm x 12 mm (2.9 kg) + ring gear: 100 x the rotor (paper: J_f >> J_m)
  output: 5.0e-3     # carrier, output shaft and reflected load

friction:
  viscous:           # N m s/rad: bearing and seal drag, paper scale 1e-4 .. 1e-3
    motor: 2.0e-5
    flywheel: 1.0e-4
    output: 5.0e-4
  coulomb:           # N m: seals and bearings
    motor: 0.005
    flywheel: 0.01
    output: 0.03
  smooth_speed: 0.1  # rad/s (1 rpm): below the 1.5 rad/s speed quantum of a 4096-count encoder at 1 kHz

motor:
  torque_max: 7.2        # N m, peak torque of the 750 W class (3 x rated 2.4 N m)
  power_max: 1500.0      # W, short-time power of drive + motor (2 x rated)
  speed_max: 524.0       # rad/s, 5000 rpm maximum speed
  torque_constant: 0.55  # N m / A (230 V servo of this class)
  current_loop_tau: 2.0e-4  # s, current loop bandwidth about 800 Hz
  encoder_cpr: 4096      # counts per revolution (12-bit absolute)

clutch:
  type: viscous
  current_max: 3.0       # A, coil rating
  coil_tau: 0.005        # s, coil L/R with the driver's current regulator (24 V boost)
  coil_slew: 200.0       # A/s, supply 24 V over coil inductance 0.12 H
  coupling_min: 0.02     # N m s/rad: residual drag at 0 A (the table's first value)
  coupling_max: 2.0      # N m s/rad at current_max
  coupling_table:        # [A, N m s/rad]: eddy-current coupling, saturating with the iron
    - [0.0, 0.02]
    - [0.5, 0.25]
    - [1.0, 0.70]
    - [1.5, 1.20]
    - [2.0, 1.60]
    - [2.5, 1.85]
    - [3.0, 2.00]
  safe_state: release

clutch_heat:             # the eddy-current rotor's heat (hil/settings/clutch_heat.py, docs/model.md); not the coil's
  capacity: 460.0        # J/K: the rotor drum, about 1.0 kg of copper-faced steel (steel 460 J/(kg K)); an
                         #   estimate from the clutch's size class, not a measurement of this pair
  time_constant: 400.0   # s: cooling G = C / tau = 1.15 W/K, a 0.05 m^2 drum at about 23 W/(m^2 K)
                         #   (natural convection with the rotor's own stirring)
  ambient: 25.0          # deg C
  coefficient: 0.0039    # 1/K: copper's resistivity coefficient; the eddy coupling goes with 1 / resistivity
  limit: 150.0           # deg C: the rotor's bearing grease and the coil beside it (class F, 155 deg C)

control:
  # --- tuned gains: written by `hil tune --config <this file> --write` (docs/tuning.md): budget 48
  #     evaluations per strategy on train-profile, train-multisine, train-overload; do not edit by hand, run it again
  #     baseline: J 9.117 -> 8.158 (tracking 4.15, chatter 1.11, coupling chatter 0, losses 2.9) in 28 evaluations; at a bound: integral_share
  #     energy_shaping: J 8.368 -> 7.097 (tracking 3.25, chatter 0.536, coupling chatter 0.00773, losses 3.3) in 48 evaluations
  #     predictive: J 5.194 -> 4.056 (tracking 0.488, chatter 0.179, coupling chatter 0.0957, losses 3.29) in 48 evaluations
  #     buffer: J 7.782 -> 6.497 (tracking 0.293, chatter 0.201, coupling chatter 0.602, losses 5.4) in 48 evaluations; at a bound: speed_filter
  baseline:
    bandwidth: 18.7516
    kp: 0.755688
    ki: 35.4259
  energy_shaping:
    bandwidth: 15.685
    k_w: 0.316053
    c0: 1.45423
    k1: 0.00106808
    k2: 1.0968e-05
  predictive:
    weights:
      torque_rate: 20.0981
      clutch_heat: 13.6615
      coupling_rate: 43.734
  buffer:
    bandwidth: 287.981
    observer_bandwidth: 713.984
    speed_filter: 100
    charge_rate: 19.497
    hold_fraction: 0.321493
  # provenance (docs/tuning.md): per strategy the budget and the fingerprint of the pair, the procedure and the gains
  tuned:
    baseline: {budget: 48, fingerprint: c46ce05dc06786e5}
    energy_shaping: {budget: 48, fingerprint: b8e242b093727175}
    predictive: {budget: 48, fingerprint: 5454626ef8157257}
    buffer: {budget: 48, fingerprint: 77fef6a7d68c7b68}
  # --- end of the tuned gains

drivers:
  motor:
    protocol: odrive         # ODrive CAN Simple (dbc/odrive-cansimple.dbc), firmware 0.6: axis 0
    node_id: 1               # axis0.config.can.node_id: frames 0x020..0x03F (node_id << 5 | cmd_id)
    watchdog_timeout: 0.1    # s: axis0.config.watchdog_timeout, with axis0.config.enable_watchdog = True
    odrive:
      heartbeat_rate: 0.02   # s: axis0.config.can.heartbeat_msg_rate_ms = 20 (the bus budget above)
      torques_rate: 0.02     # s: axis0.config.can.torques_msg_rate_ms = 20
    # and axis0.config.can.encoder_msg_rate_ms = 1 (once per control period at service.rate_hz 1000)
  encoder_drive:             # axis 1: its encoder on the output shaft (carrier), never armed
    protocol: odrive
    node_id: 3               # axis1.config.can.node_id: frames 0x060..0x07F (node 2's 0x040 is drive.dbc's
                             #   StateRequest); axis1.config.enable_watchdog = False (the service sends it nothing)
    odrive:
      heartbeat_rate: 0.02   # s: axis1.config.can.heartbeat_msg_rate_ms = 20
      torques_rate: 0.0      # axis1.config.can.torques_msg_rate_ms = 0
    # and axis1.config.can.encoder_msg_rate_ms = 1, axis1.requested_state left IDLE
  speeds:
    w_o: encoder_drive       # the output's speed from axis 1's Get_Encoder_Estimates (w_f: the encoder node's)
