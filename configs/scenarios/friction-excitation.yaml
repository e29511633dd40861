# Friction excitation (60 s) for the online adaptation (service.adaptation on or monitor, docs/estimator.md):
# the run in which the adaptation's learner can tell the motor's and the flywheel's friction apart.
#
# Why a run of its own: the unknown load takes up every torque along the output, so the one balance that
# tells the friction is the load-free one, b Q_m - a Q_f = b tau_e - b F_m(w_m) + a F_f(w_f) + a T_c; it
# holds the shafts' friction only while the clutch carries no torque (otherwise the clutch factor's own
# uncertainty there is larger than the friction: docs/estimator.md), and it tells F_m from F_f only while
# w_m and w_f move apart. In Exp 1/5 style running neither happens (the friction gate is open in 0.0 % of
# the periods). Here the clutch is released (current 0) for the whole run, the motor speed swings slowly
# between +-30 % of speed_max, both directions, and the load alternates between +-1.5 N m at another,
# incommensurate frequency, so the output and through it the flywheel move on their own.
#
# Only a clutch that carries nothing when released tells the friction this way: a friction plate. A viscous
# (eddy-current) or MR clutch keeps a drag at zero current (c(0) s, T_y(0)), which closes the friction gate;
# there `hil identify` (identify.yaml) is the way to the friction.
#
#     hil run --config configs/friction-plate.yaml --scenario configs/scenarios/friction-excitation.yaml
#
# No strategy runs: the identification's loop holds the motor speed on its setpoint (as identify.yaml).
name: friction-excitation
duration: 60.0
initial: {w_m: 0.0, w_f: 0.0}
load:
  quasi_periodic: {offset: 0.0, amplitude: 1.5, frequency_hz: 0.23}   # N m on the output, both signs
excitation:
  bandwidth: 3.0                     # rad/s: the speed loop's
  speed_limit: 0.35                  # the setpoint clamped to +-35 % of motor.speed_max
  torque_limit: 0.95                 # the loop's torque within 95 % of motor.torque_max
  speed:                             # fraction of motor.speed_max
    quasi_periodic: {offset: 0.0, amplitude: 0.3, frequency_hz: 0.11}
  motor_torque:                      # fraction of motor.torque_max, on top of the loop's
    noise: {std: 0.05, cutoff_hz: 40.0, seed: 7}
  clutch_current: 0.0                # released throughout: no clutch torque (a friction plate)
