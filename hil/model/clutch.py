"""Clutch tables: forward (equations.clutch_capacity) and inverse, current for a wanted table value.

The inverse of a non-decreasing table takes the smallest current that reaches the value, saturated to
[0, i_max]: a flat (saturated) stretch of an MR yield table maps to its start.
"""

from __future__ import annotations

import numpy as np

from hil.model.params import Params


def current_for_value(p: Params, y):
    """Smallest current i in [0, i_max] with table(i) >= y (y clipped to the reachable range)."""
    xs = np.asarray(p.table_x)
    ys = np.asarray(p.table_y)
    y = np.asarray(y, dtype=float)
    y_hi = float(np.interp(p.i_max, xs, ys))
    yc = np.clip(y, ys[0], y_hi)
    k = np.clip(np.searchsorted(ys, yc, side="left"), 1, len(ys) - 1)
    y0, y1 = ys[k - 1], ys[k]
    x0, x1 = xs[k - 1], xs[k]
    frac = np.where(y1 > y0, (yc - y0) / np.where(y1 > y0, y1 - y0, 1.0), 0.0)
    i = np.where(yc <= ys[0], 0.0, x0 + frac * (x1 - x0))
    out = np.clip(i, 0.0, p.i_max)
    return float(out) if out.ndim == 0 else out
