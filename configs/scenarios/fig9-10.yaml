# The paper's Figures 9 and 10: the output dynamics under energy shaping (Fig. 9: stability, damping by
# the energy exchange rather than by more motor torque) and a sharp change of the external load (Fig. 10:
# the predictive strategy's smaller deviation and faster recovery). Speed held at 40 rad/s; the load
# steps from 0.5 to 3 N m at 0.5 s (within the motor's limits). Energy shaping with the exchange on and
# off (the coupling held at control.fixed_coupling), and the predictive strategy.
name: fig9-10-load-step
duration: 2.0                       # s
initial: {w_m: 40.0, w_f: 40.0}
reference: 40.0                     # rad/s
load:                               # N m
  steps: [[0.0, 0.5], [0.5, 3.0]]
compare:
  - {label: "A: energy shaping", strategy: energy_shaping}
  - {label: "A: exchange off", strategy: energy_shaping, exchange: off}
  - {label: "B: predictive", strategy: predictive}
