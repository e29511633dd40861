"""The SIGNALs a scenario is written in (the scenario contract; hil.scenario reads them, the bench, the
plant and the identification's excitation evaluate them).

A SIGNAL is a number (constant) or one of

    {steps: [[t, v], ...]}        piecewise constant, v from t on, 0 before the first
    {table: [[t, v], ...]}        piecewise linear, held outside
    {sine: {amplitude, frequency_hz, offset, phase}}      phase in rad
    {quasi_periodic: {amplitude: SIGNAL, frequency_hz: SIGNAL, offset}}
                                  offset + A(t) sin(2 pi integral_0^t f) (smooth under frequency modulation)
    {noise: {std, cutoff_hz, seed}}  band-limited: a seeded random-phase multisine below cutoff_hz,
                                  defined at every t (the same value whatever the sampling)
    {sum: [SIGNAL, ...]}

Signals are pure functions of time: ``signal(t)`` takes a float or a numpy array of times in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.schema import _MISSING, MAGNITUDE, Problems, Section


class Signal:
    def __call__(self, t):
        arr = np.asarray(t, dtype=float)
        out = self.values(np.atleast_1d(arr))
        return float(out[0]) if arr.ndim == 0 else out

    def values(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def integral(self, t: np.ndarray) -> np.ndarray:
        """integral_0^t of the signal; numeric on a fine grid unless a subclass knows it exactly."""
        t = np.asarray(t, dtype=float)
        t_end = float(np.max(t)) if t.size else 0.0
        grid = np.linspace(0.0, max(t_end, 1e-9), max(2, int(t_end / 1e-4) + 2))
        v = self.values(grid)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(grid))])
        return np.interp(t, grid, cum)


@dataclass(frozen=True)
class Constant(Signal):
    value: float

    def values(self, t):
        return np.full(t.shape, self.value)

    def integral(self, t):
        return self.value * np.asarray(t, dtype=float)


@dataclass(frozen=True)
class Steps(Signal):
    points: tuple[tuple[float, float], ...]

    def values(self, t):
        ts = np.array([p[0] for p in self.points])
        vs = np.concatenate([[0.0], [p[1] for p in self.points]])
        return vs[np.searchsorted(ts, t, side="right")]

    def integral(self, t):
        """Exact: the sum of v_k (t - t_k) over the steps taken (each step's change from the one before)."""
        t = np.asarray(t, dtype=float)
        ts = np.array([p[0] for p in self.points])
        dv = np.diff(np.concatenate([[0.0], [p[1] for p in self.points]]))
        return _antiderivative_steps(t, ts, dv) - _antiderivative_steps(np.zeros(1), ts, dv)[0]


@dataclass(frozen=True)
class Table(Signal):
    points: tuple[tuple[float, float], ...]

    def values(self, t):
        return np.interp(t, [p[0] for p in self.points], [p[1] for p in self.points])

    def integral(self, t):
        """Exact (piecewise quadratic), so a quasi-periodic signal with a table frequency costs the same at
        every t (the numeric default integrates from 0, slower the later the time)."""
        t = np.asarray(t, dtype=float)
        xs = np.array([p[0] for p in self.points])
        vs = np.array([p[1] for p in self.points])
        return _antiderivative_table(t, xs, vs) - _antiderivative_table(np.zeros(1), xs, vs)[0]


@dataclass(frozen=True)
class Sine(Signal):
    amplitude: float
    frequency_hz: float
    offset: float = 0.0
    phase: float = 0.0

    def values(self, t):
        return self.offset + self.amplitude * np.sin(2 * np.pi * self.frequency_hz * t + self.phase)

    def integral(self, t):
        t = np.asarray(t, dtype=float)
        w = 2 * np.pi * self.frequency_hz
        if w == 0.0:
            return (self.offset + self.amplitude * math.sin(self.phase)) * t
        return self.offset * t + self.amplitude * (math.cos(self.phase) - np.cos(w * t + self.phase)) / w


@dataclass(frozen=True)
class QuasiPeriodic(Signal):
    amplitude: Signal
    frequency_hz: Signal
    offset: float = 0.0

    def values(self, t):
        phase = 2 * np.pi * self.frequency_hz.integral(t)
        return self.offset + self.amplitude.values(t) * np.sin(phase)


@dataclass(frozen=True)
class Noise(Signal):
    std: float
    cutoff_hz: float
    seed: int = 0
    components: int = 64
    _f: np.ndarray = field(init=False, repr=False, compare=False)
    _phi: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        rng = np.random.default_rng(self.seed)
        object.__setattr__(self, "_f", rng.uniform(0.0, self.cutoff_hz, self.components))
        object.__setattr__(self, "_phi", rng.uniform(0.0, 2 * np.pi, self.components))

    def values(self, t):
        amp = self.std * math.sqrt(2.0 / self.components)  # each cosine has variance amp^2 / 2
        return amp * np.cos(2 * np.pi * np.outer(t, self._f) + self._phi).sum(axis=1)

    def integral(self, t):
        t = np.asarray(t, dtype=float)
        amp = self.std * math.sqrt(2.0 / self.components)
        w = 2 * np.pi * np.maximum(self._f, 1e-300)
        tt = np.atleast_1d(t)
        out = amp * ((np.sin(np.outer(tt, w) + self._phi) - np.sin(self._phi)) / w).sum(axis=1)
        return out.reshape(t.shape)


@dataclass(frozen=True)
class Sum(Signal):
    terms: tuple[Signal, ...]

    def values(self, t):
        out = np.zeros(t.shape)
        for s in self.terms:
            out = out + s.values(t)
        return out

    def integral(self, t):
        return sum((s.integral(t) for s in self.terms), np.zeros(np.shape(t)))


def _antiderivative_table(t: np.ndarray, xs: np.ndarray, vs: np.ndarray) -> np.ndarray:
    """An antiderivative of the piecewise-linear table (held constant outside [xs[0], xs[-1]]) at t."""
    dx = np.diff(xs)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (vs[1:] + vs[:-1]) * dx)])  # at each xs, from xs[0]
    k = np.clip(np.searchsorted(xs, t, side="right") - 1, 0, max(len(xs) - 2, 0))
    if len(xs) == 1:
        return vs[0] * (t - xs[0])
    u = np.clip(t, xs[0], xs[-1]) - xs[k]
    slope = (vs[k + 1] - vs[k]) / dx[k]
    inside = cum[k] + vs[k] * u + 0.5 * slope * u * u
    return inside + np.where(t < xs[0], vs[0] * (t - xs[0]), 0.0) + np.where(t > xs[-1], vs[-1] * (t - xs[-1]), 0.0)


def _antiderivative_steps(t: np.ndarray, ts: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """An antiderivative of the steps signal (0 before ts[0], the change dv[k] from ts[k] on) at t."""
    return (np.maximum(np.subtract.outer(np.atleast_1d(t), ts), 0.0) * dv).sum(axis=1).reshape(np.shape(t))


SIGNAL_KINDS = ("steps", "table", "sine", "quasi_periodic", "noise", "sum")


def parse_signal(value: Any, key: str, problems: Problems) -> Signal:
    """A SIGNAL from YAML; problems recorded with the key path, a zero signal returned on error."""
    if value is _MISSING:  # already recorded as required
        return Constant(0.0)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not Section.finite(value):
            problems.add(key, value, f"must be a finite number within +-{MAGNITUDE:g}")
            return Constant(0.0)
        return Constant(float(value))
    if not isinstance(value, dict) or len(value) != 1:
        problems.add(key, value, "a SIGNAL is a number or a mapping with one of " + ", ".join(SIGNAL_KINDS))
        return Constant(0.0)
    (kind, body), = value.items()
    sub = f"{key}.{kind}"
    if kind in ("steps", "table"):
        sec = Section({kind: body}, key, problems)
        pts = sec.table(kind, min_rows=1)
        if pts is None:
            return Constant(0.0)
        return Steps(pts) if kind == "steps" else Table(pts)
    if kind == "sine":
        sec = Section(body, sub, problems)
        sig = Sine(sec.number("amplitude"), sec.number("frequency_hz", nonneg=True),
                   sec.number("offset", 0.0), sec.number("phase", 0.0))
        sec.finish()
        return sig
    if kind == "quasi_periodic":
        sec = Section(body, sub, problems)
        amp = parse_signal(sec.raw("amplitude"), sec.key("amplitude"), problems)
        freq = parse_signal(sec.raw("frequency_hz"), sec.key("frequency_hz"), problems)
        sig = QuasiPeriodic(amp, freq, sec.number("offset", 0.0))
        sec.finish()
        return sig
    if kind == "noise":
        sec = Section(body, sub, problems)
        sig = Noise(sec.number("std", nonneg=True), sec.number("cutoff_hz", positive=True),
                    sec.number("seed", 0, integer=True, nonneg=True, fallback=0))
        sec.finish()
        return sig
    if kind == "sum":
        if not isinstance(body, list) or not body:
            problems.add(sub, body, "must be a non-empty list of SIGNALs")
            return Constant(0.0)
        return Sum(tuple(parse_signal(v, f"{sub}[{k}]", problems) for k, v in enumerate(body)))
    problems.add(key, value, f"unknown SIGNAL kind {kind!r}: use a number or one of " + ", ".join(SIGNAL_KINDS))
    return Constant(0.0)
