"""Measurements on a run's time series that the claims' rules apply: smoothing, the load's fast changes, a
signal's roughness, lead/lag by cross-correlation with its bootstrap interval, the pulses' windows, the
open-loop run's stage end, the sample-wise power balance and the recovery time."""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from hil.bench.claims.base import RULES, _e

def _smooth(x: np.ndarray, t: np.ndarray, window: float) -> np.ndarray:
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(1, int(round(window / dt)))
    if n <= 1 or len(x) < n:
        return np.asarray(x, dtype=float)
    xp = np.pad(np.asarray(x, dtype=float), (n // 2, n - 1 - n // 2), mode="edge")  # no dip at the ends
    return np.convolve(xp, np.ones(n) / n, mode="valid")


def load_changes(t: np.ndarray, T_L: np.ndarray, min_rate: float = 0.2) -> list[tuple[float, float]]:
    """Intervals where the (0.25 s smoothed) load changes fast: |dT_L/dt| above half its maximum and above
    min_rate N m/s."""
    if len(t) < 3:
        return []
    s = _smooth(T_L, t, 0.25)
    d = np.abs(np.gradient(s, t))
    thr = max(0.5 * float(np.max(d)), min_rate)
    on = d > thr
    out, k = [], 0
    while k < len(on):
        if on[k]:
            j = k
            while j + 1 < len(on) and on[j + 1]:
                j += 1
            out.append((float(t[k]), float(t[j])))
            k = j + 1
        else:
            k += 1
    return out


def roughness(t: np.ndarray, x: np.ndarray, window: float = 0.05) -> float:
    """RMS of the time derivative of x smoothed over `window` s (W/s for a power)."""
    if len(t) < 3:
        return 0.0
    return float(np.sqrt(np.mean(np.gradient(_smooth(x, t, window), t) ** 2)))


def _xcorr_best(x: np.ndarray, y: np.ndarray, L: int) -> tuple[int, float]:
    """(k, r): the shift k in [-L, L] samples maximising |corr(x(t), y(t + k))|."""
    x = x - np.mean(x)
    y = y - np.mean(y)
    n = len(x)
    best = (0, 0.0)
    for k in range(-L, L + 1):
        a, b = (x[: n - k], y[k:]) if k >= 0 else (x[-k:], y[: n + k])
        den = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        r = float(np.sum(a * b) / den) if den > 0 else 0.0
        if abs(r) > abs(best[1]):
            best = (k, r)
    return best


def lead_lag(t: np.ndarray, x: np.ndarray, y: np.ndarray, max_lag: float = 0.5) -> tuple[float, float]:
    """(lag, r): the shift tau (s) in [-max_lag, max_lag] maximising |corr(x(t), y(t + tau))| and that
    correlation. tau < 0: y moves before x (y leads)."""
    dt = float(np.median(np.diff(t)))
    L = min(int(max_lag / dt), len(x) // 4)
    k, r = _xcorr_best(np.asarray(x, float), np.asarray(y, float), L)
    return k * dt, r


def lead_interval(t: np.ndarray, x: np.ndarray, y: np.ndarray, max_lag: float = 0.5, step: float = 0.01,
                  n_boot: int = RULES["bootstrap"], block: float = RULES["block"],
                  seed: int = 0) -> tuple[float, float, float, float]:
    """(lag, r, lo, hi): the best lag of y against x (``lead_lag``, on a ``step`` s grid) and its 95 %
    moving-block bootstrap interval: ``n_boot`` series of (x, y) blocks of ``block`` s drawn with
    replacement (blocks longer than max_lag keep the pairs' dependence at every lag tested), seeded."""
    grid = np.arange(float(t[0]), float(t[-1]), step)
    xs, ys = np.interp(grid, t, x), np.interp(grid, t, y)
    n, L = len(grid), min(int(round(max_lag / step)), len(grid) // 4)
    k0, r0 = _xcorr_best(xs, ys, L)
    b = max(L + 1, int(round(block / step)))
    if n < 2 * b:
        return k0 * step, r0, math.nan, math.nan
    rng = np.random.default_rng(seed)
    lags = []
    for _ in range(n_boot):
        starts = rng.integers(0, n - b + 1, size=int(math.ceil(n / b)))
        idx = np.concatenate([np.arange(s, s + b) for s in starts])[:n]
        lags.append(_xcorr_best(xs[idx], ys[idx], L)[0] * step)
    lo, hi = np.percentile(lags, [2.5, 97.5])
    return k0 * step, r0, float(lo), float(hi)



def _pulse_windows(t: np.ndarray, T_L: np.ndarray) -> tuple[np.ndarray, float]:
    """The samples of the load pulses (T_L above the midpoint of its base and peak) and the base load."""
    base, peak = float(np.percentile(T_L, 10)), float(np.max(T_L))
    return T_L > 0.5 * (base + peak), base



def _stage_end(t: np.ndarray, c_cmd: np.ndarray) -> float:
    """The end of the acceleration stage of the open-loop run: the first time the clutch input (coupling or
    coil current) rises 5 % above its initial value (the clutch engaging)."""
    c0 = float(c_cmd[0])
    up = np.nonzero(c_cmd > 1.05 * c0 + 1e-12)[0]
    return float(t[up[0]]) if len(up) else float(t[-1])


def power_balance_sampled(tel: Mapping[str, np.ndarray]) -> float:
    """The paper's check of Fig. 5: the sample-wise numerical derivative of E against the power terms at the
    samples (P_motor - P_mesh - P_load - P_clutch - P_visc - P_dry), max |difference| / max |net power|."""
    t = np.asarray(tel["t"], float)
    if len(t) < 3:
        return math.nan
    net = np.asarray(tel["P_motor"], float) - np.asarray(tel["P_load"], float) - np.asarray(tel["P_clutch"], float)
    for k in ("P_mesh", "P_visc", "P_dry"):
        if k not in tel:
            return math.nan
        net = net - np.asarray(tel[k], float)
    dE = np.gradient(np.asarray(tel["E"], float), t)
    scale = float(np.max(np.abs(net)))
    return float(np.max(np.abs(dE - net)) / scale) if scale > 0 else math.nan




def recovery_time(tel: Mapping[str, np.ndarray], band: float) -> float | None:
    """The time from the largest deviation until |e| stays within ``band`` (s); None if it never does."""
    t, e = np.asarray(tel["t"], float), np.abs(_e(tel))
    k = int(np.argmax(e))
    outside = np.nonzero(e[k:] > band)[0]
    if len(outside) == 0:
        return 0.0
    last = k + int(outside[-1])
    return None if last >= len(t) - 1 else float(t[last + 1] - t[k])
