# Paper experiment 5 (its Figure 16), the ablation: is the improvement due to the internal energy
# exchange or only to the algorithm? Three configurations on one reference with smooth regime changes:
# A, the baseline (classical speed PI, clutch held at the fixed coupling); B with the energy exchange
# disabled (predictive, coupling held at control.fixed_coupling); B in full (predictive, coupling free
# within [coupling_min, coupling_max]).
name: exp5-ablation
duration: 10.0                      # s
initial: {w_m: 30.0, w_f: 30.0}
reference:                          # rad/s: plateaus joined by smooth (raised-cosine-like) transitions
  sum:
    - table: [[0.0, 30.0], [1.0, 30.0], [1.25, 33.0], [1.75, 57.0], [2.0, 60.0], [4.0, 60.0], [4.25, 57.5],
              [4.75, 42.5], [5.0, 40.0], [7.0, 40.0], [7.25, 44.0], [7.75, 66.0], [8.0, 70.0]]
    - sine: {amplitude: 2.0, frequency_hz: 0.5}
load:                               # N m: regime changes of the load as well
  sum:
    - table: [[0.0, 0.5], [2.5, 0.5], [3.0, 2.0], [5.5, 2.0], [6.0, 1.0], [8.5, 1.0], [9.0, 2.5]]
    - noise: {std: 0.05, cutoff_hz: 0.5, seed: 5}
compare:
  - {label: "A: baseline", strategy: baseline}
  - {label: "B: exchange off", strategy: predictive, exchange: off}
  - {label: "B: full", strategy: predictive}
  # ablation for the explanation of claim 1: what the preview brings with the coupling held (not plotted)
  - {label: "B: off, no preview", strategy: predictive, exchange: off, preview: off}
