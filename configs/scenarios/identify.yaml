# Identification run (60 s) for `hil identify`: excites every parameter of a motor/clutch pair's config
# (inertias, friction per shaft, mesh efficiency, the clutch map, the coil's lag and slew) while staying
# safe on a drive whose numbers are not known yet. No strategy runs: a low-bandwidth PI holds the motor
# speed w_m on the setpoint `excitation.speed`, torque is added on top of it and the coil current is
# commanded directly. Every value is a fraction of the pair's own limits (speed of motor.speed_max, torque
# of motor.torque_max, current of clutch.current_max), so this one file runs on every pair; the motor speed
# setpoint never exceeds speed_limit (35 % of speed_max used here; the power limit's corner of the shipped
# pairs is at 40 %). The clutch only dissipates, so the flywheel and the output stay within the motor's
# speed range; the service's watchdogs (staleness, E2E, overspeed, Willis, driver faults) stay active.
#
#     hil run --config C --scenario configs/scenarios/identify.yaml --telemetry run.csv
#     hil identify --config C --telemetry run.csv --out fitted.yaml --report report/
#
# Segments (what each excites and why; docs/identification.md has the reasoning):
#   A  0-9 s    clutch released, motor speed at +-15 % and +-35 % of speed_max, broadband torque: the motor
#               side alone (J_m + a^2 J_o, and J_o through the flywheel's small reaction a b J_o), motor
#               and output friction at several speeds in both directions, the mesh efficiency (motoring and
#               braking quadrants), the clutch's zero-current drag at large slip.
#   B  9-17 s   clutch engaged (70 % current): the drive moves nearly as one body; speed steps of both
#               signs: J_m + J_f + J_o and the friction of all three shafts together, the flywheel's
#               friction at several speeds; a friction clutch sticks and slips on the torque peaks.
#   C  17-41 s  the clutch map: the current ramps 5 % -> 100 % -> 5 % while the motor speed swings around
#               the flywheel's (slip of both signs), mean speed positive on the way up and negative on the
#               way down; every current of the table is crossed twice with slip, so each breakpoint of
#               c(i) / T_y(i) / T_cap(i) is seen from both sides.
#   D  41-51 s  the coil: 20 current steps of mixed size (small ones show the lag, large ones the slew
#               limit), timed 1..9 ms off the clutch driver's 10 ms feedback grid so the lag is sampled at
#               every phase; then a 1 -> 25 Hz current sweep; the motor keeps a slip so the torque follows.
#   E  51-60 s  held out for validation (`hil identify --hold-out 9`): speed and current both varied in a
#               way the fit has not seen (quasi-periodic speed, current steps and ramps), back to rest.
name: identify
duration: 60.0
initial: {w_m: 0.0, w_f: 0.0}
load: 0.0                            # no external load: the fit takes the load column as known (here 0)
excitation:
  bandwidth: 3.0                     # rad/s on the rigid drive; about 150 rad/s with the clutch released
  speed_limit: 0.35                  # the setpoint is clamped to +-35 % of motor.speed_max
  torque_limit: 0.95                 # the loop's own torque stays within 95 % of motor.torque_max
  speed:                             # fraction of motor.speed_max
    sum:
      - table: [[0.0, 0.0], [1.0, 0.0],
                [1.5, 0.15], [3.0, 0.15], [3.5, 0.35], [5.0, 0.35],          # A: +15 %, +35 %
                [6.0, -0.15], [7.0, -0.15], [7.5, -0.35], [9.0, -0.35],      # A: -15 %, -35 %
                [9.5, -0.2], [10.5, -0.2], [11.5, 0.2], [13.0, 0.2],         # B: rigid drive, both signs
                [13.5, 0.35], [15.0, 0.35], [16.0, 0.05], [17.0, 0.05],
                [17.5, 0.12], [29.0, 0.12], [30.0, -0.12], [41.0, -0.12],    # C: mean speed up / down
                [41.5, 0.1], [51.0, 0.1],                                    # D: a slip for the coil steps
                [51.5, 0.0], [59.0, 0.0], [60.0, 0.0]]                       # E: see below, then rest
      - quasi_periodic:                                                     # C: swing around the flywheel
          amplitude: {table: [[17.0, 0.0], [17.5, 0.08], [40.5, 0.08], [41.0, 0.0]]}
          frequency_hz: 0.8
      - quasi_periodic:                                                     # D: slow swing, slip kept
          amplitude: {table: [[41.0, 0.0], [41.5, 0.05], [50.5, 0.05], [51.0, 0.0]]}
          frequency_hz: 0.5
      - quasi_periodic:                                                     # E: validation, both signs
          amplitude: {table: [[51.0, 0.0], [52.0, 0.25], [58.0, 0.2], [59.0, 0.0]]}
          frequency_hz: {table: [[51.0, 0.3], [59.0, 0.6]]}
  motor_torque:                      # fraction of motor.torque_max, added to the loop's torque
    sum:
      - noise: {std: 0.08, cutoff_hz: 40.0, seed: 7}                         # broadband: inertias, eta
      - quasi_periodic:                                                     # C: slip at high currents
          amplitude: {table: [[17.0, 0.0], [17.5, 0.7], [40.5, 0.7], [41.0, 0.0]]}
          frequency_hz: 1.3
  clutch_current:                    # fraction of clutch.current_max (clamped to 0..1)
    sum:
      - table: [[0.0, 0.0], [9.0, 0.0], [9.05, 0.7], [17.0, 0.7],           # A released, B engaged
                [17.05, 0.05], [29.0, 1.0], [41.0, 0.05],                   # C: ramp up, ramp down
                [41.0001, 0.0], [51.0, 0.0],                                # D: the steps below
                [51.0001, 0.3], [52.5, 0.3], [52.55, 0.8], [54.0, 0.8],      # E: steps and ramps
                [56.0, 0.15], [57.0, 0.6], [58.5, 0.6], [58.55, 0.0]]
      - steps: [[41.0005, 0.3], [41.2535, 0.4], [41.5065, 0.35], [41.7595, 0.9], [42.0025, 0.1],
                [42.2555, 0.6], [42.5085, 0.55], [42.7515, 1.0], [43.0045, 0.05], [43.2575, 0.5],
                [43.5005, 0.45], [43.7535, 0.8], [44.0065, 0.2], [44.2595, 0.7], [44.5025, 0.65],
                [44.7555, 0.15], [45.0085, 0.25], [45.2515, 0.95], [45.5045, 0.5], [45.7575, 0.5],
                [51.0, 0.0]]
      - quasi_periodic:                                                     # D: 1 -> 25 Hz sweep
          amplitude: {table: [[45.99, 0.0], [46.0, 0.3], [51.0, 0.3], [51.001, 0.0]]}
          frequency_hz: {table: [[46.0, 1.0], [51.0, 25.0]]}
