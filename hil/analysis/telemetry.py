"""Telemetry: one row per control period, SI units, columns per the telemetry contract.

The contract's columns come first, in the contract's order; extra columns follow. A run's telemetry
is a dict of equal-length numpy arrays; CSV is the file form.
"""

from __future__ import annotations

import csv
import io
import os
from typing import Iterable, Mapping

import numpy as np

CONTRACT_COLUMNS = ("t", "w_ref", "w_m", "w_f", "w_o", "tau_cmd", "tau_m", "c_cmd", "i_cmd", "i_clutch",
                    "T_c", "T_L", "E", "P_motor", "P_load", "P_clutch", "P_fw")


def ordered_columns(names: Iterable[str]) -> list[str]:
    names = list(names)
    first = [c for c in CONTRACT_COLUMNS if c in names]
    return first + [c for c in names if c not in first]


def write_csv(path: str, telemetry: Mapping[str, np.ndarray]) -> None:
    """Write atomically (temp file + rename) so a reader never sees half a file."""
    cols = ordered_columns(telemetry.keys())
    data = np.column_stack([np.asarray(telemetry[c], dtype=float) for c in cols])
    buf = io.StringIO()
    buf.write(",".join(cols) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.10g")
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(buf.getvalue())
    os.replace(tmp, path)


def read_csv(path: str) -> dict[str, np.ndarray]:
    with open(path, encoding="utf-8") as fh:
        header = next(csv.reader(fh))
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, k] for k, name in enumerate(header)}
