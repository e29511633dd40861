# Electromagnetic single-plate friction clutch pair: the same 750 W servo, planetary stage and flywheel,
# with a dry friction clutch between ring and carrier. Stick-slip: slipping T_c = T_cap(i) sign(s),
# stuck while the torque it must carry is within T_cap(i). A locked gear makes the clutch carry about
# tau_m / a = 4 tau_m while accelerating, so the clutch is sized for 24 N m: the class of a size-5
# 24 V electromagnetic single-plate clutch (about 25 N m static, 1 A coil, armature about 30 ms).
name: friction-plate

gear: {z_sun: 24, z_ring: 72, efficiency: 0.97}     # a = 0.25, b = 0.75

inertia:             # kg m^2
  motor: 1.5e-4
  flywheel: 1.5e-2
  output: 5.5e-3     # carrier + armature disc + reflected load

friction:
  viscous: {motor: 2.0e-5, flywheel: 1.0e-4, output: 5.0e-4}   # N m s/rad
  coulomb: {motor: 0.005, flywheel: 0.01, output: 0.03}        # N m
  smooth_speed: 0.1

motor:
  torque_max: 7.2
  power_max: 1500.0
  speed_max: 524.0
  torque_constant: 0.55
  current_loop_tau: 2.0e-4
  encoder_cpr: 4096

clutch:
  type: friction
  current_max: 1.0       # A, rated coil current (24 V, 24 ohm, 24 W)
  coil_tau: 0.030        # s, coil L/R and armature pull-in
  coil_slew: 100.0       # A/s, 24 V over 0.24 H
  coupling_min: 0.02     # N m s/rad: the controller's coupling range
  coupling_max: 2.0
  capacity_table:        # [A, N m]: transmissible torque; nothing until the armature pulls in
    - [0.0, 0.0]
    - [0.2, 2.0]
    - [0.4, 9.0]
    - [0.6, 16.0]
    - [0.8, 21.0]
    - [1.0, 24.0]
  safe_state: release
