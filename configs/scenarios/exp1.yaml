# Paper experiment 1 (its Figure 12): tracking of a quasi-periodic output speed reference, slow
# amplitude and frequency modulation, smooth load variation (regime changes at about 3 s and 8 s) and a
# low-frequency random disturbance. Strategy A (energy shaping, reactive) against Strategy B
# (predictive); the classical baseline is run beside them for reference.
# Experiments 2-4 analyse this same run (exp2.yaml .. exp4.yaml repeat it; the bench runs it once).
name: exp1-quasi-periodic
duration: 12.0                      # s
initial: {w_m: 40.0, w_f: 40.0}     # start at the reference's mean speed, the gear rigid
reference:                          # rad/s: 40 + A(t) sin(2 pi integral f)
  quasi_periodic:
    offset: 40.0
    amplitude: {table: [[0.0, 10.0], [6.0, 20.0], [12.0, 12.0]]}      # rad/s, slow modulation
    frequency_hz: {table: [[0.0, 0.25], [6.0, 0.6], [12.0, 0.35]]}    # Hz, slow modulation
load:                               # N m on the output
  sum:
    - table: [[0.0, 0.5], [2.5, 0.5], [3.5, 1.5], [7.5, 1.5], [8.5, 0.8]]   # smooth regime changes
    - noise: {std: 0.1, cutoff_hz: 0.5, seed: 1}                           # low-frequency disturbance
compare:
  - {label: "A: energy shaping", strategy: energy_shaping}
  - {label: "B: predictive", strategy: predictive}
  - {label: "baseline (classical)", strategy: baseline}
  # ablations and counterfactuals the claims' rules and explanations use (not in the plots):
  - {label: "B: exchange off", strategy: predictive, exchange: off}   # Exp. 4: the exchange on vs off
  - {label: "B: no preview", strategy: predictive, preview: off}      # Exp. 1: what the preview brings
  - {label: "A: load held", strategy: energy_shaping, load: held}     # Exp. 2-4: the run without the load's
  - {label: "B: load held", strategy: predictive, load: held}         #   changes (held at its t = 0 value)
