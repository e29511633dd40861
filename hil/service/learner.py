"""The adaptation's own filter (``service.adaptation`` monitor or on): the slow parameters learnt beside the
control's filter, never inside it.

The service's Kalman filter (hil.service.estimator.Kalman) gives the strategies their speeds and load. It
predicts with the config's model times the factors the adaptation has handed over (``Kalman.use``: the
Params vector it is called with; the config's own until a factor is handed over, hil.service.adaptation),
and it carries no factor in its state. The ``Learner`` is a second filter on the same inputs, the same step
with the factors ADAPTED in its state (``ekf_function(adapt=True)``): its speeds and load are its own and
go nowhere; only its factors and their uncertainty are read (``adapted``).

Why two filters, not one with the factors in its state: a factor's uncertainty widens the speeds'
prediction and takes a share of every correction in a joint filter, so the control's speeds and load moved
whenever the adaptation ran at all, drift or none (on the undrifted drive, Exp 5 with PLL drives: the
predictive strategy's true RMS error +1.47 % with ``monitor``, docs/estimator.md), and ``monitor`` was not
"estimate and report, do not use". Here, with nothing handed over, the control's filter is the filter of
``adaptation: off`` bit for bit; a handed-over factor changes only its model's numbers, as the oracle's
given the truth does. The price: one more compiled call per cycle (benchmarks/bench_control.py).

Both start from the same frames (``start_state``) and again after a gap in the cycles; beyond that each
starts again only on its own innovations (beyond RESET_SIGMA: a learner far from a drifted truth is not
thrown back by the control's filter, whose model is the config's until a hand-over), the learner keeping
the factors learnt so far, their spread back to the prior's.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

# the slow parameters learnt: factors on the config's clutch law (its whole table), on the motor's and the
# flywheel's friction (b and T_d alike); not the output's: the unknown load there takes it up
ADAPTED = ("clutch", "friction_m", "friction_f")
NADAPT = len(ADAPTED)
# the learner's theta after the control filter's (hil.service.estimator's NTHETA): drift rates (clutch, friction),
# excitation thresholds (clutch torque at the config's law, N m; shaft speed, rad/s), bounds (clutch lo, hi;
# friction lo, hi), CALM_SIGMA, SLIP_SIGMA, TURN_NOISE
NTHETA_ADAPT = 11
CALM_SIGMA = 3.0  # an innovation beyond this many standard deviations: the period teaches the factors nothing
# a friction plate's torque is its capacity times the sign of its slip: near zero slip it sticks and slips by turns,
# each turn a period off the model's (model error, not evidence on the capacity; docs/estimator.md, the no-drift
# runs). Its factor learns only while the learner's slip is SLIP_SIGMA standard deviations off 0 (its sign sure);
# otherwise, while it can carry torque, the learner's speeds (which go nowhere) take TURN_NOISE x the model noise
SLIP_SIGMA = 3.0
TURN_NOISE = 5.0
PRIOR_SD = (0.1, 0.2, 0.2)  # the factors' standard deviation before any data (a config from `hil identify`)
BOUNDS = ((0.1, 3.0), (0.1, 5.0), (0.1, 5.0))  # physical: a clutch keeps 10 .. 300 % of its law, friction >= 0.1 x


def start_state(x: np.ndarray, P: np.ndarray, n: int, factors: Sequence[float], prior_sd: Sequence[float],
                chans: Sequence[Any], pll: Sequence[bool], load0_var: float, w: tuple[float, float, float],
                reported: tuple[float, float, float]) -> None:
    """A filter's first state, in place: the speeds ``w`` = (w_m, w_f, w_o by Willis) measured, the load 0
    with ``load0_var``, the factors (as many as given: none for the control's filter) at their values with
    the prior's spread, each PLL channel locked on its shaft (its speed the ``reported`` one, else ``w``'s)."""
    na = len(factors)
    x[:] = 0.0
    x[:3] = (w[0], w[1], 0.0)
    P[:] = 0.0
    P[0], P[n + 1], P[2 * n + 2] = max(chans[0].var, 1e-4), max(chans[1].var, 1e-4), load0_var
    for j in range(na):
        x[3 + j] = factors[j]
        P[(3 + j) * (n + 1)] = prior_sd[j] ** 2
    k = 3 + na
    for j in range(3):
        if pll[j]:
            v = reported[j]
            x[k + 1] = v if v == v else w[j]
            P[k * n + k] = chans[j].detector_var
            P[(k + 1) * n + k + 1] = 1e-4 + chans[j].var
            k += 2


class Learner:
    """The factors' filter (module docstring): ``fun`` the adaptive step, called on the control filter's own
    inputs ``inp`` (u, z, m: written once a cycle by the estimator) with the config's Params ``pvec``."""

    def __init__(self, fun: Any, inp: np.ndarray, pvec: np.ndarray, theta: np.ndarray, n: int, na: int,
                 prior_sd: Sequence[float]):
        self.n, self.na = n, na
        self.prior_sd = tuple(prior_sd)
        self.pvec = pvec.copy()  # the config's: the factors are relative to it, whatever the control uses
        self.theta = theta
        self._sets = [(np.zeros(n), np.zeros(n * n), np.zeros(2)) for _ in range(2)]
        self.nu = np.zeros(3)
        self._calls = []
        for k in (0, 1):
            buf, trig = fun.buffer()
            src, dst = self._sets[k], self._sets[1 - k]
            for i, a in enumerate((src[0], src[1], src[2], inp[0:2], inp[2:5], inp[5:8], self.pvec, theta)):
                buf.set_arg(i, memoryview(a))
            for i, a in enumerate((dst[0], dst[1], dst[2], self.nu)):
                buf.set_res(i, memoryview(a))
            self._calls.append((buf, trig))
        self._k = 0
        self.act = self._sets[0][2]  # (delivered motor torque, coil current) now, as the learner carries them
        self.factors = [1.0] * na  # the last estimate: kept over a restart
        self.started = False
        self.resets = 0

    def start(self, chans: Sequence[Any], pll: Sequence[bool], load0_var: float, w: tuple[float, float, float],
              reported: tuple[float, float, float], act: np.ndarray) -> None:
        """Start from the frames as the control's filter does (``act``: its actuators), the factors kept."""
        x, P, a = self._sets[self._k]
        if self.started:
            self.factors = x[3:3 + self.na].tolist()
        start_state(x, P, self.n, self.factors, self.prior_sd, chans, pll, load0_var, w, reported)
        a[:] = act
        self.started = True

    def step(self, limit: float = math.inf) -> bool:
        """One period on the shared inputs; True when an innovation is beyond ``limit`` standard deviations
        (nan: not)."""
        k = self._k
        self._calls[k][1]()
        self._k = k ^ 1
        self.act = self._sets[k ^ 1][2]  # an attribute, not a property: read every cycle
        n0, n1, n2 = self.nu.tolist()
        return abs(n0) > limit or abs(n1) > limit or abs(n2) > limit

    def adapted(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """(the factors now, their standard deviations); None before the first frames."""
        if not self.started:
            return None
        na, n = self.na, self.n
        x, P = self._sets[self._k][0], self._sets[self._k][1]
        return (tuple(x[3:3 + na].tolist()),
                tuple(math.sqrt(max(float(P[(3 + j) * (n + 1)]), 0.0)) for j in range(na)))
