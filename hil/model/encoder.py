"""The speed estimates a drive computes from an encoder's count, written once for both sides: the virtual
drives report them (``firmware_sim.encoder``), the controller's estimator models their lag and noise
(``hil.service.estimator``). Config: ``drivers.motor`` / ``drivers.encoder`` ``speed_estimator``.

* ``m_method``: the count difference over the last ``window`` periods, (n_k - n_k-W) 2 pi / (cpr W dt): the
  mean speed over the window, quantised to 2 pi / (cpr W dt) (1.53 rad/s at 4096 counts, W = 1, 1 kHz).
* ``pll``: the tracking loop of ODrive's encoder (and moteus'): a position estimate advanced by the speed
  estimate each sample, the count error against it corrects both, proportionally (kp = 2 bandwidth) and
  integrally (ki = kp^2 / 4 = bandwidth^2: critically damped); a speed estimate under 0.5 dt ki snaps to
  zero (ODrive: no dither at standstill). A type-2 loop: no speed error at a constant acceleration, a
  speed resolution far below the count's, a lag of about 1 / bandwidth to changes of the acceleration.
  Stable while dt kp < 1 (ODrive refuses the gain otherwise; the config reader here).

Counts are ``floor(theta cpr / 2 pi + 0.5)`` (zero mid-count: no toggling at rest), so the count the PLL's
position estimate implies is ``floor(pos + 0.5)``.
"""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi
ESTIMATORS = ("m_method", "pll")


class Pll:
    """One encoder's tracking PLL (counts and counts/s inside; ``speed`` in rad/s)."""

    __slots__ = ("dt", "kp", "ki", "pos", "vel", "scale", "snap")

    def __init__(self, period: float, bandwidth: float, cpr: int = 1):
        if not period > 0 or not bandwidth > 0:
            raise ValueError("pll: period and bandwidth must be positive")
        self.dt = float(period)
        self.kp = 2.0 * bandwidth
        self.ki = 0.25 * self.kp * self.kp
        if not self.dt * self.kp < 1.0:
            raise ValueError(f"pll: bandwidth {bandwidth:g} rad/s unstable at a {period:g} s sample "
                             f"(needs 2 bandwidth period < 1)")
        self.scale = TWO_PI / cpr  # rad per count
        self.snap = 0.5 * self.dt * self.ki
        self.pos = 0.0
        self.vel = 0.0

    def seed(self, count: int, speed: float) -> None:
        """Locked on a shaft at this count turning at ``speed`` rad/s."""
        self.pos = float(count)
        self.vel = speed / self.scale if speed == speed else 0.0

    def step(self, count: int) -> float:
        """One sample of the count; the speed estimate, rad/s."""
        dt = self.dt
        pos = self.pos + dt * self.vel
        delta = count - math.floor(pos + 0.5)
        self.pos = pos + dt * self.kp * delta
        vel = self.vel + dt * self.ki * delta
        self.vel = 0.0 if abs(vel) < self.snap else vel
        return self.vel * self.scale

    def noise_gain(self, samples: int = 0) -> float:
        """Sum of squares of the linearised loop's speed response (rad/s) to a one-radian step of the count's
        angle error at one sample: times the angle quantisation's variance (2 pi / cpr)^2 / 12, the variance
        of the speed estimate (the loop's detector treated as linear)."""
        n = samples or int(20.0 / (self.kp * self.dt)) + 100  # many time constants
        dt, kp, ki = self.dt, self.kp, self.ki
        pos = vel = 0.0
        total = 0.0
        for k in range(n):
            theta = 1.0 if k == 0 else 0.0
            pos += dt * vel
            e = theta - pos
            pos += dt * kp * e
            vel += dt * ki * e
            total += vel * vel
        return total
