"""Incremental encoder with CPR quantisation and the speed estimate a drive computes from it.

The count is floor(theta * cpr / 2 pi + 0.5) of the true shaft angle. The speed estimate
(``drivers.*.speed_estimator``, the arithmetic in ``hil.model.encoder``, which the controller's estimator
models too) is either the count difference over the last ``window`` control periods (M-method):

    w_est(t_k) = (n_k - n_{k-window}) * 2 pi / cpr / (window * dt)

i.e. the mean speed over the window, quantised to 2 pi / (cpr * window * dt) (1.53 rad/s for 4096
counts at 1 kHz and window 1), or a tracking PLL on the count (ODrive's, sampled once a period), whose
speed is smooth but lags about 2 / bandwidth. A stuck encoder stops counting; when it recovers it counts
on from the frozen value (the counts of the window are lost, as on an incremental encoder), so no speed
spike.
"""

from __future__ import annotations

import math
from collections import deque

from hil.model.encoder import Pll

TWO_PI = 2.0 * math.pi
_floor, _NAN = math.floor, math.nan  # (globals: three shafts a period)


class Encoder:
    """Counts and speed estimate of one shaft; deterministic, no I/O."""

    __slots__ = ("_history", "_last_raw", "_offset", "_scale", "cpr", "period", "speed", "stuck", "window", "pll")

    def __init__(self, cpr: int, period: float, window: int = 1, estimator: str = "m_method",
                 bandwidth: float = 300.0):
        if cpr < 1 or window < 1 or period <= 0:
            raise ValueError("encoder: cpr, window and period must be positive")
        self.cpr = int(cpr)
        self.period = float(period)
        self.window = int(window)
        self.pll = Pll(self.period, bandwidth, self.cpr) if estimator == "pll" else None
        self._scale = TWO_PI / (self.cpr * self.window * self.period)  # rad/s per count of difference
        self._history: deque[int] = deque(maxlen=self.window + 1)
        self._offset = 0  # counts lost while stuck
        self._last_raw = 0
        self.stuck = False
        self.speed = math.nan  # nan until the window is full

    @property
    def quantum(self) -> float:
        """Speed resolution of the estimate, rad/s."""
        return self._scale

    def raw_count(self, theta: float) -> int:
        return math.floor(theta * self.cpr / TWO_PI + 0.5)  # zero mid-count: no toggling at rest

    @property
    def count(self) -> int:
        return self._history[-1] if self._history else 0

    @property
    def valid(self) -> bool:
        return len(self._history) > self.window

    def seed(self, theta: float, speed: float) -> None:
        """Start as if the shaft had turned at ``speed`` for the whole window before ``theta``."""
        self._history.clear()
        self._offset = 0
        self._last_raw = self.raw_count(theta)
        for j in range(self.window, 0, -1):
            self._history.append(self.raw_count(theta - speed * j * self.period))
        self._history.append(self._last_raw)
        if self.pll is not None:  # locked on the shaft: the next sample steps the loop
            self.pll.seed(self._last_raw, speed)
            self.speed = self.pll.vel * self.pll.scale
            return
        self._update_speed()

    def clear(self) -> None:
        """Power-up: no history (the estimate is nan until the window has filled)."""
        self._history.clear()
        self._offset = 0
        self.speed = math.nan

    def sample(self, theta: float) -> float:
        """Read the shaft at the end of a period; returns the speed estimate (nan until valid)."""
        raw = _floor(theta * self.cpr / TWO_PI + 0.5)  # raw_count, inline (three shafts a period)
        h = self._history
        if self.stuck and h:
            self._offset += raw - self._last_raw
        self._last_raw = raw
        h.append(raw - self._offset)
        if self.pll is None:  # _update_speed's M-method, inline
            self.speed = speed = (h[-1] - h[0]) * self._scale if len(h) > self.window else _NAN
            return speed
        self._update_speed()
        return self.speed

    def _update_speed(self) -> None:
        h = self._history
        if self.pll is None:
            self.speed = (h[-1] - h[0]) * self._scale if len(h) > self.window else math.nan
            return
        pll = self.pll
        if len(h) == 1:  # power-up: locked on the first count at rest
            pll.seed(h[-1], 0.0)
        w = pll.step(h[-1]) if len(h) > 1 else 0.0
        self.speed = w if len(h) > self.window else math.nan
