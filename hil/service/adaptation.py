"""The adaptation (``service.adaptation``): what the service does with the estimator's slow parameters.

    ad = Adaptation(cfg, estimator, controller, diagnostics, period)
    if cycle >= ad.due: ad.refresh(cycle)       # in the housekeeping, after the cycle's command is out

The monitor's Kalman filter estimates, beside the speeds and the load, factors on the config's clutch law
and on the motor's and the flywheel's friction (hil.service.estimator.ADAPTED, docs/estimator.md). Every
``service.adaptation_period`` this room reads them once and

* puts them, with their standard deviations, into the telemetry's columns (``estimator.adapt_row``,
  hil.analysis.telemetry.ADAPT_COLUMNS) and the AdaptDiag frame (sent by the link at its DBC period);
* logs ONE warning line when a factor leaves 1 by more than ``service.adaptation_band`` with its 95 %
  interval outside the band too, for ``SETTLE`` (0.5 s) of refreshes in a row (the drive has drifted from
  its config: run ``hil identify`` again), and one info line when it comes back;
* with ``on``, hands them to the controller (``Controller.adapt``) and to the control's filter
  (``Kalman.use``; the factors are learnt by a filter of their own, hil.service.learner): the clutch map
  inverse and every strategy (Strategy.set_params) run on the adapted model from the next update, the
  filter predicts with it, and the clutch heat estimate (hil.service.heat, ``law_factor``) runs on the
  adapted law; a factor whose 95 % interval is still wider than the band (the prior before the data, a
  friction the run does not excite), or has not been narrower for ``SETTLE`` yet, is handed over as 1, the
  config's, and so is one within ``service.adaptation_deadband`` of 1 (beyond it: handed over, given back
  under half of it): estimation noise on an undrifted drive never moves the control, which is then
  adaptation off's bit for bit; with ``monitor`` nothing is handed over.

``off``: the filter carries no factors (hil.service.estimator as before), nothing here runs after the first
refresh. The refresh costs a few microseconds once per period; with ``on`` a hand-over (a Params, the clutch maps, the
predictive solver's model: about 80 us for the predictive strategy) happens only when a factor moved by more
than ``STEP`` (0.2 %) since the last one, never on the cycles between.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from hil.config import Config
from hil.protocol.messages import AdaptationMode, AdaptDiag

log = logging.getLogger("hil.service")

NAN = math.nan
NAMES = ("clutch law", "motor friction", "flywheel friction")  # hil.service.estimator.ADAPTED, for the log
MODES = {"off": AdaptationMode.OFF, "monitor": AdaptationMode.MONITOR, "on": AdaptationMode.ON}
Z95 = 1.96
STEP = 0.002  # a factor moved by more than this fraction since the last hand-over: the controller gets it (on)
# s a factor's verdict must hold, refresh after refresh, before it counts (the warning, the hand-over): a drift
# of the clutch or the friction takes seconds to hours, while the filter's start, with the load estimate still
# settling beside the factors, can swing the clutch factor for about 0.1 s (friction-plate, the buffer strategy
# releasing a slipping plate at 0.02-0.06 A on exp6: 1.0 -> 0.50 +- 0.07 -> 0.83 +- 0.04 -> 0.99 within 0.15 s,
# which warned and was handed over before it settled)
SETTLE = 0.5


class Adaptation:
    """The adaptation's slow loop (module docstring)."""

    def __init__(self, cfg: Config, estimator: Any, controller: Any, diagnostics: Any, period: float):
        sc = cfg.service
        self.mode = sc.adaptation if getattr(estimator, "adapting", False) else "off"
        self.estimator = estimator
        self.controller = controller
        self.diagnostics = diagnostics
        self.every = max(1, int(round(sc.adaptation_period / period)))
        self.band = sc.adaptation_band
        self.settle = max(1, math.ceil(SETTLE / (self.every * period) - 1e-9))  # refreshes a verdict must hold
        self._outside = [0, 0, 0]  # consecutive refreshes each factor's 95 % interval was outside the band
        self._known = [0, 0, 0]  # ... its 95 % interval was narrower than the band (determined by the data)
        self.due = 0 if self.mode != "off" else math.inf  # the cycle of the next refresh
        self.drifted = [False, False, False]
        self.warnings = 0
        self.applied = 0  # refreshes handed to the controller (on)
        self.used = (1.0, 1.0, 1.0)  # the factors the controller runs on (on)
        self.deadband = sc.adaptation_deadband
        self.adopted = [False, False, False]  # each factor handed over (beyond the dead band)
        self.frame = AdaptDiag(MODES[self.mode])  # the latest AdaptDiag's values
        if diagnostics is not None:
            diagnostics.adapt = self.frame

    def refresh(self, cycle: int) -> None:
        """Read the estimates, report them, warn on a drift, hand them over (on)."""
        self.due = cycle + self.every
        got = self.estimator.adapted()
        if got is None:
            return
        k, sd = got
        self.estimator.adapt_row = (k[0], sd[0], k[1], sd[1], k[2], sd[2])
        f = self.frame
        f.k_clutch, f.k_clutch_sd, f.k_friction_m, f.k_friction_f = k[0], sd[0], k[1], k[2]
        band, settle, outside, known = self.band, self.settle, self._outside, self._known
        for j in range(3):
            off = abs(k[j] - 1.0)
            outside[j] = outside[j] + 1 if off - Z95 * sd[j] > band else 0
            known[j] = known[j] + 1 if Z95 * sd[j] < band else 0
            if not self.drifted[j] and outside[j] >= settle:
                self.drifted[j] = True
                self.warnings += 1
                log.warning("adaptation: the %s is at %.0f %% of the config's (95 %%: %.0f .. %.0f %%), beyond the "
                            "band of +-%.0f %%: the drive has drifted from its config; run `hil identify` again",
                            NAMES[j], 100 * k[j], 100 * (k[j] - Z95 * sd[j]), 100 * (k[j] + Z95 * sd[j]), 100 * band)
            elif self.drifted[j] and off < band:
                self.drifted[j] = False
                log.info("adaptation: the %s is back within +-%.0f %% of the config's (%.0f %%)", NAMES[j],
                         100 * band, 100 * k[j])
        if self.mode == "on":  # a factor the data have not determined yet (its 95 % interval wider than the
            # band: the prior, or a friction the run does not excite; or not for SETTLE yet) stays the config's,
            # and so does one within the dead band of 1 (beyond it: handed over; given back under half of it)
            dead, adopted = self.deadband, self.adopted
            for j in range(3):
                off = abs(k[j] - 1.0)
                adopted[j] = known[j] >= settle and (off > dead or (adopted[j] and off >= 0.5 * dead))
            used = tuple(k[j] if adopted[j] else 1.0 for j in range(3))
            last = self.used
            # handed over when one moved by more than STEP since the last hand-over (a refresh of the model
            # costs the predictive strategy about 80 us: not every period for a factor that creeps), or when
            # one is given back (the config's exactly)
            if any(abs(used[j] - last[j]) > STEP * last[j] or (used[j] == 1.0) != (last[j] == 1.0)
                   for j in range(3)):
                pa = self.controller.adapt(used)
                use = getattr(self.estimator, "use", None)
                if use is not None:  # the control's filter predicts with them too (the learner stays on the config)
                    use(pa)
                self.used = used
                self.applied += 1
                heat = getattr(self.controller, "heat", None)
                if heat is not None:  # the clutch heat estimate on the adapted law: the factor besides its own
                    # k(T) (the filter's factor is the whole law's scale, heat and drift together)
                    # (not handed over: the heat model's own k(T) on the config's law, as before any data)
                    heat.law_factor = used[0] / heat.model.law_scale(heat.T) if adopted[0] else 1.0

    def stats(self) -> dict[str, int]:
        return {"adaptation_warnings": self.warnings, "adaptation_applied": self.applied}
