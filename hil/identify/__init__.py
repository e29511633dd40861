"""Identification: a motor/clutch pair's config from a recorded run, on the model's own equations
(docs/identification.md).

* ``excitation``: the loop of an identification run (the scenario's ``excitation:`` section: a
  low-bandwidth motor speed loop with torque and coil-current excitation in fractions of the pair's
  limits), run by the controller service (``hil run --scenario identify``) and offline (``hil simulate``).
* ``record``: a run as the fit sees it (the measured signals only), from telemetry CSV or a CAN log.
* ``coil``: the clutch driver's coil (lag, slew) from the commanded and the measured current.
* ``kernel``: the integrator's substep with parameter sensitivities (CasADi forward derivatives, compiled).
* ``fit``: output-error fitting of the mechanics and the clutch map (multiple shooting, Levenberg-Marquardt
  with the segments' initial speeds eliminated), intervals, correlations, held-out validation.
* ``pipeline``: the whole identification (checks, coil, mechanics, validation) -> the config's values.
* ``output``: FITTED.yaml (BASE with the fitted values, comments kept, provenance per value).
* ``report``: the parameter table, what is poorly determined, the validation, residual plots.
* ``truth``: perturbed configs, the hidden truths of the tests and the benchmark.
"""
