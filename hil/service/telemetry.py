"""The service's telemetry: one row per control cycle, built by column name, streamed to CSV or kept in
memory.

``CycleRecorder`` holds the column layout (``COLUMNS``: the contract's columns first, then
``EXTRA_COLUMNS``, then a caller's extra columns) and builds each row by column name: ``ROW`` says, for
every column by name, which of the cycle's values it is (the Feedback's speeds, the Health's ages, the
command, the physics columns of ``MeasuredTerms``, ...); the row follows the layout's order whatever the
order of ROW (a column without a rule, or a rule without a column, is an error when the recorder is
built, never a shifted column).

Columns: speeds, tau_m (what the driver reports delivering) and i_clutch are the controller's
measurements (latest good frames, whatever the estimator); tau_cmd is the strategy's demand before any
limit (outside RUNNING: the ramp value), tau_out and i_cmd what was sent; T_c is the clutch law at the
measured current and slip (a stuck friction clutch: the rigid-body torque from the load, within its
capacity); E, P_motor, P_load,
P_clutch from the measured w_m, w_f by model.md (w_o and s by Willis, as hil.model.equations.powers);
P_fw = -J_f w_f dw_f/dt with a first-order filtered (service.derivative_tau) difference of the measured
w_f; T_L is the scenario's load when the reference is a scenario, else the strategy's load estimate T_hat
(nan when none). Then e = w_ref - w_o, the slip, T_hat, tau_out, the strategy's status (index in
hil.control.types.STATUSES; an open-loop run OPEN_LOOP_STATUS, outside RUNNING -1) and solve time, state,
fault, the drivers' states, message ages (cycles since the last good frame), E2E failures so far, the
cycle number, wake-up lateness, read / update / write times (s) and overruns; then what the strategy
ran on: w_m_est, w_f_est, w_o_est (the estimator's speeds, hil.service.estimator: the frames' with
service.estimator.kind held), T_L_est (the Kalman filter's load estimate, N m; nan without one) and
bridged (which feedback this cycle's values carried forward by the model because its frame was missing:
1 MotorFb, 2 EncoderFb, 3 both; 0 none); T_clutch_est (deg C, the controller's estimate of the clutch's own
temperature) and c_floor (N m s/rad, the lower coupling bound of its heat derating, the least coupling the
clutch's heat allows; near 0 far from the limit), hil.service.heat, nan when the config's clutch_heat is off;
then the adaptation's estimates (hil.analysis.telemetry.ADAPT_COLUMNS: k_clutch, k_friction_m, k_friction_f,
the factors on the config's clutch law and motor / flywheel friction, each with its standard deviation
``_sd``: 95 % = +-1.96 sd), refreshed every service.adaptation_period (nan with adaptation off, before the
first frames, or with an estimator without a model).

Sinks:

``CsvTelemetry`` formats each row as it comes (a few microseconds, after the cycle's command is sent),
keeps the formatted lines of the last ``flush_every`` rows and writes them out together (one write and
one flush), so a long run needs constant memory; ``flush()`` (on a fault, on SIGINT/SIGTERM) and
``close()`` (every exit path) push out whatever is pending: nothing recorded is lost. The header holds
the telemetry contract's columns first (hil.analysis.telemetry.CONTRACT_COLUMNS), so
``hil.analysis.telemetry.read_csv`` and the metrics read it like a simulation's.

``MemoryTelemetry`` keeps rows in preallocated numpy blocks (the in-process bench); ``columns()`` gives
the dict of arrays of ``hil.analysis``.

``MeasuredTerms`` computes the contract's physics columns (T_c, E and the power terms) from the
controller's measurements, by the model's own equations (hil.model.equations).
"""

from __future__ import annotations

import logging
import math
import os
import struct
import time
from typing import Any, Callable, Sequence

import numpy as np

from hil.analysis.telemetry import ADAPT_COLUMNS, CONTRACT_COLUMNS, ordered_columns, write_units
from hil.control.types import STATUSES, Command, Feedback
from hil.errors import HilError
from hil.model import Params, equations as eq
from hil.protocol.recording import ROTATE_CHECK
from hil.service.heat import NO_HEAT

log = logging.getLogger("hil.service")
NAN = math.nan
EXTRA_COLUMNS = ("e", "slip", "T_hat", "tau_out", "status", "solve_time", "state", "fault", "motor_state",
                 "clutch_state", "encoder_status", "age_motor", "age_encoder", "age_clutch", "e2e_failures",
                 "cycle", "late", "t_read", "t_update", "t_write", "overruns", "w_m_est", "w_f_est", "w_o_est", "T_L_est",
                 "bridged", "T_clutch_est", "c_floor") + ADAPT_COLUMNS
COLUMNS = CONTRACT_COLUMNS + EXTRA_COLUMNS
NO_ADAPT = (NAN,) * len(ADAPT_COLUMNS)
STATUS_CODE = {s: float(k) for k, s in enumerate(STATUSES)}
OPEN_LOOP_STATUS = float(len(STATUSES))  # status column of an open-loop scenario run


class MeasuredTerms:
    """model.md's energy and power terms from measured speeds (as hil.model.equations.powers): w_o and the
    slip s by Willis from w_m, w_f; T_c by the clutch law at the measured coil current and slip (a stuck
    friction clutch, |s| under ``slip_floor``: the rigid-body torque T_stick from the load, within its
    capacity); P_fw = -J_f w_f dw_f/dt with a first-order filtered (time constant ``derivative_tau`` s)
    difference of w_f. One call per control period (``period`` s), in order: it holds the filter state."""

    def __init__(self, p: Params, clutch_kind: str, slip_floor: float, period: float, derivative_tau: float):
        self.p = p
        self.friction = clutch_kind == "friction"
        self.slip_floor = slip_floor
        self.period = period
        self.alpha = period / (derivative_tau + period)
        self.dwf = 0.0
        self.wf_prev = NAN
        self.segments = eq.table_segments(p.table_x, p.table_y)  # the table's slopes formed once (1 kHz)

    def of(self, w_m: float, w_f: float, tau_m: float, i: float, s: float, T_L: float) -> tuple[float, ...]:
        """(T_c, E, P_motor, P_load, P_clutch, P_fw), nan where a measurement is missing."""
        T_c = self.clutch_torque(i, s, w_m, w_f, tau_m, T_L)
        if not (w_m == w_m and w_f == w_f):
            return T_c, NAN, NAN, NAN, NAN, NAN
        p = self.p
        E = eq.kinetic_energy(p, w_m, w_f)
        P_motor = tau_m * w_m
        P_load = T_L * eq.output_speed(p, w_m, w_f)
        P_clutch = (T_c if T_c == T_c else 0.0) * s
        wp = self.wf_prev
        if wp == wp:
            self.dwf += self.alpha * ((w_f - wp) / self.period - self.dwf)
        self.wf_prev = w_f
        return T_c, E, P_motor, P_load, P_clutch, -p.J_f * w_f * self.dwf

    def clutch_torque(self, i: float, s: float, w_m: float, w_f: float, tau_m: float, T_L: float) -> float:
        if i != i or s != s:
            return NAN
        p = self.p
        if not self.friction:
            return eq.clutch_torque_smooth(p, eq.FLOAT, i, s, self.segments)
        cap = eq.clutch_capacity(p, eq.FLOAT, i, self.segments)
        if abs(s) >= self.slip_floor:
            return math.copysign(cap, s)
        if T_L != T_L:
            return NAN
        _, T_stick = eq.locked(p, eq.FLOAT, w_m, w_f, tau_m, T_L)
        return cap if T_stick > cap else (-cap if T_stick < -cap else T_stick)


class TelemetrySink:
    columns: tuple[str, ...] = ()
    rows = 0

    def open(self, columns: Sequence[str]) -> None:
        self.columns = tuple(columns)

    def row(self, values: Sequence[float]) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class CsvTelemetry(TelemetrySink):
    """One CSV row per cycle. ``rotation`` (hil.protocol.recording.Rotation): after so many bytes or seconds
    the present file is closed (complete, with its header) and the next part opens (``run.csv`` ->
    ``run.1.csv`` -> ...: recording.fresh_path); ``paths`` lists the parts written."""

    def __init__(self, path: str, flush_rows: int = 100, digits: int = 10, rotation: Any = None):
        self.path = str(path)
        folder = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(folder):
            raise HilError(f"telemetry {self.path}: folder {folder} does not exist")
        if os.path.isdir(self.path):
            raise HilError(f"telemetry {self.path}: is a directory, expected a CSV file name")
        self.flush_rows = max(1, int(flush_rows))
        self.digits = digits
        self.rotation = rotation
        self.paths: list[str] = []
        self._fh = None
        self._pending: list[str] = []
        self.rows = 0
        self.closed = False
        self._check_at = 0

    def open(self, columns: Sequence[str]) -> None:
        cols = tuple(columns)
        if ordered_columns(cols)[:len(CONTRACT_COLUMNS)] != list(CONTRACT_COLUMNS):
            raise HilError("telemetry: the contract's columns must come first")
        self.columns = cols
        self._fmt = ",".join([f"%.{self.digits}g"] * len(cols)) + "\n"
        self._open_part(self.path)

    def _open_part(self, path: str) -> None:
        try:
            self._fh = open(path, "w", encoding="utf-8", newline="")
        except OSError as exc:
            raise HilError(f"telemetry {path}: cannot write ({exc.strerror})") from None
        self.paths.append(path)
        self._fh.write(",".join(self.columns) + "\n")
        self._fh.flush()
        try:
            write_units(path, self.columns)  # the units sidecar <path>.units.json (hil.analysis.telemetry)
        except OSError as exc:
            raise HilError(f"telemetry {path}: cannot write its units sidecar ({exc.strerror})") from None
        self._opened = time.monotonic()
        self._check_at = self.rows + ROTATE_CHECK

    def _rotate(self) -> None:
        from hil.protocol.recording import fresh_path

        self.flush()
        self._fh.close()
        nxt = str(fresh_path(self.path))
        self._open_part(nxt)
        log.info("telemetry: part %d: %s", len(self.paths), nxt)

    def row(self, values: Sequence[float]) -> None:
        if self.rotation and self.rows >= self._check_at:  # before the row: a part opens only with a row to hold
            self._check_at = self.rows + ROTATE_CHECK
            self.flush()
            if self.rotation.due(self._fh.tell(), time.monotonic() - self._opened):
                self._rotate()
        self._pending.append(self._fmt % (values if values.__class__ is tuple else tuple(values)))  # the row: a tuple
        self.rows += 1
        if len(self._pending) >= self.flush_rows:
            self.flush()

    def flush(self) -> None:
        if self._fh is None or self.closed:
            return
        if self._pending:
            self._fh.write("".join(self._pending))
            self._pending.clear()
        self._fh.flush()

    def close(self) -> None:
        if self._fh is None or self.closed:
            return
        self.flush()
        try:
            os.fsync(self._fh.fileno())
        except OSError:
            pass
        self._fh.close()
        self.closed = True


class MdfTelemetry(CsvTelemetry):
    """``--telemetry x.mf4``: rows streamed as CsvTelemetry does to ``x.mf4.csv`` (constant memory, flushed,
    nothing lost if the process dies), converted at close into ASAM MDF 4 with each column's unit
    (hil.analysis.telemetry.write_mdf, asammdf: the optional extra ``mdf``); the CSV is removed once the
    .mf4 is written (kept, with a warning, if the conversion fails)."""

    def __init__(self, path: str, flush_rows: int = 100, digits: int = 10, rotation: Any = None):
        if not mdf_telemetry_available():
            raise HilError(f"telemetry {path}: .mf4 needs asammdf, not installed here: install the mdf extra: "
                           "pip install '.[mdf]' in the project folder")
        self.mdf_path = str(path)
        super().__init__(f"{path}.csv", flush_rows, digits, rotation)

    def mdf_paths(self) -> list[str]:
        """The .mf4 of each part: x.mf4, then x.1.mf4, x.2.mf4, ... (rotation)."""
        base = self.mdf_path[:-4] if self.mdf_path.lower().endswith(".mf4") else self.mdf_path
        return [self.mdf_path if k == 0 else f"{base}.{k}.mf4" for k in range(len(self.paths))]

    def close(self) -> None:
        was_open = self._fh is not None and not self.closed
        super().close()
        if not was_open:
            return
        from hil.analysis.telemetry import read_csv, units_path, write_mdf

        for part, mdf in zip(self.paths, self.mdf_paths()):
            try:
                write_mdf(mdf, read_csv(part))
            except Exception as exc:  # the CSV keeps the run: never lose it to a failed conversion
                log.warning("telemetry: %s not written (%s); the rows are in %s", mdf, exc, part)
                continue
            for f in (part, units_path(part)):
                try:
                    os.remove(f)
                except OSError:
                    pass


def mdf_telemetry_available() -> bool:
    """asammdf imports here (about 0.3 s: asked only for an .mf4 path)."""
    try:
        import asammdf  # noqa: F401
    except ImportError:
        return False
    return True


def telemetry_sink(path: str, flush_rows: int, rotation: Any = None) -> CsvTelemetry:
    """The file sink of ``--telemetry PATH``: MDF 4 for .mf4, else CSV."""
    cls = MdfTelemetry if str(path).lower().endswith(".mf4") else CsvTelemetry
    return cls(path, flush_rows, rotation=rotation)


class MemoryTelemetry(TelemetrySink):
    def __init__(self, block: int = 4096):
        self.block = block
        self._blocks: list[np.ndarray] = []
        self._k = block
        self.rows = 0

    def open(self, columns: Sequence[str]) -> None:
        self.columns = tuple(columns)
        # a row's doubles into the block's buffer in one call (each value as float(): the bits numpy stores)
        self._pack = struct.Struct(f"{len(self.columns)}d").pack_into
        self._stride = 8 * len(self.columns)

    def row(self, values: Sequence[float]) -> None:
        if self._k == self.block:
            self._blocks.append(np.empty((self.block, len(self.columns))))
            self._buf = memoryview(self._blocks[-1]).cast("B")
            self._k = 0
        try:
            self._pack(self._buf, self._k * self._stride, *values)
        except struct.error:  # a value struct does not take (or a row of another length): numpy's rules, as before
            self._blocks[-1][self._k] = values
        self._k += 1
        self.rows += 1

    def array(self) -> np.ndarray:
        if not self._blocks:
            return np.empty((0, len(self.columns)))
        return np.concatenate(self._blocks)[:self.rows]

    def columns_dict(self) -> dict[str, np.ndarray]:
        data = self.array()
        return {name: data[:, k].copy() for k, name in enumerate(self.columns)}


class NullTelemetry(TelemetrySink):
    """Telemetry off (timing statistics are still kept)."""

    def row(self, values: Sequence[float]) -> None:
        self.rows += 1


def command_columns(cmd: Command | None, open_loop: bool, tau_out: float) -> tuple[float, float, float, float, float]:
    """(tau_cmd, c_cmd, T_hat, status, solve_time) of the cycle's command: a strategy's as it asked (its
    status index in STATUSES); an open-loop one's with OPEN_LOOP_STATUS; none (not driving): the torque
    the ramp sends and status -1."""
    if cmd is None:
        return tau_out, NAN, NAN, -1.0, NAN
    if open_loop:
        return cmd.tau_m, cmd.coupling, NAN, OPEN_LOOP_STATUS, NAN
    return cmd.tau_m, cmd.coupling, cmd.T_hat, STATUS_CODE.get(cmd.status, -1.0), cmd.solve_time


# Each column of COLUMNS by name: the expression that gives it from one cycle's values, the arguments of
# CycleRecorder.record (meas: the latest frames' values, fb: the cycle's Feedback (the estimator's), est: the
# estimator, h: the Health, cmd: command_columns(), phys: MeasuredTerms.of(), s: the measured slip).
ROW = {
    "t": "t", "w_ref": "w_ref", "w_m": "meas.w_m", "w_f": "meas.w_f", "w_o": "meas.w_o", "tau_cmd": "cmd[0]",
    "tau_m": "meas.tau_m", "c_cmd": "cmd[1]", "i_cmd": "i_out", "i_clutch": "meas.i_clutch", "T_c": "phys[0]",
    "T_L": "T_L", "E": "phys[1]", "P_motor": "phys[2]", "P_load": "phys[3]", "P_clutch": "phys[4]",
    "P_fw": "phys[5]",
    "e": "w_ref - meas.w_o", "slip": "s", "T_hat": "cmd[2]", "tau_out": "tau_out", "status": "cmd[3]",
    "solve_time": "cmd[4]", "state": "float(state)", "fault": "float(fault)",
    "motor_state": "NAN if h.motor_state is None else float(h.motor_state)",
    "clutch_state": "NAN if h.clutch_state is None else float(h.clutch_state)",
    "encoder_status": "NAN if h.encoder_status is None else float(h.encoder_status)",
    "age_motor": "h.age_motor", "age_encoder": "h.age_encoder", "age_clutch": "h.age_clutch",
    "e2e_failures": "h.e2e_failures", "cycle": "cycle", "late": "late", "t_read": "t_read", "t_update": "t_update",
    "t_write": "t_write", "overruns": "overruns",
    "w_m_est": "fb.w_m", "w_f_est": "fb.w_f", "w_o_est": "fb.w_o", "T_L_est": "est_T_L", "bridged": "bridged",
    "T_clutch_est": "heat.T", "c_floor": "heat.c_floor",
    **{c: f"adapt[{k}]" for k, c in enumerate(ADAPT_COLUMNS)},
}
RECORD_ARGS = ("t", "cycle", "w_ref", "T_L", "cmd", "fb", "h", "tau_out", "i_out", "state", "fault", "late", "t_read",
               "t_update", "t_write", "overruns", "meas", "est_T_L", "bridged", "heat", "adapt")


def _row_builder(columns: Sequence[str]) -> Callable[..., tuple]:
    """The function that builds one row, in the order of ``columns``, each value by its column's name in
    ROW (generated once, as collections.namedtuple builds its class: no lookups per cycle)."""
    missing, unknown = set(columns) - set(ROW), set(ROW) - set(columns)
    if missing or unknown:
        raise HilError(f"telemetry layout: no rule for {sorted(missing)}, unused rules {sorted(unknown)}")
    src = (f"def row({', '.join(RECORD_ARGS)}, phys, s):\n"
           f"    return ({', '.join(f'({ROW[c]})' for c in columns)},)\n")
    ns: dict = {"NAN": NAN}
    exec(compile(src, "<telemetry row>", "exec"), ns)  # noqa: S102 - code generated from ROW above
    return ns["row"]


class CycleRecorder:
    """One telemetry row per cycle into ``sink``, each column built by name (ROW)."""

    def __init__(self, sink: TelemetrySink, terms: MeasuredTerms, extra_columns: Sequence[str] = (),
                 extra: Callable[[], Sequence[float]] | None = None):
        self.sink = sink
        self.terms = terms
        self.columns = COLUMNS + tuple(extra_columns)
        self.extra = extra
        self._row = _row_builder(COLUMNS)
        self._a = terms.p.a

    def open(self) -> None:
        self.sink.open(self.columns)

    def physics(self, w_m: float, w_f: float, tau_m: float, i_clutch: float, T_L: float) -> tuple[float, ...]:
        """The physics columns of measured values: (T_c, E, P_motor, P_load, P_clutch, P_fw, slip); once
        per cycle, in order (P_fw's filter holds its state)."""
        s = self._a * (w_f - w_m)  # slip w_f - w_o by Willis
        return (*self.terms.of(w_m, w_f, tau_m, i_clutch, s, T_L), s)

    def record(self, t: float, cycle: int, w_ref: float, T_L: float, cmd: tuple, fb: Feedback, h: Any,
               tau_out: float, i_out: float, state: int, fault: int, late: float, t_read: float, t_update: float,
               t_write: float, overruns: int, est: Any = None, heat: Any = NO_HEAT) -> None:
        """One cycle's row (the arguments: RECORD_ARGS; ``cmd``: command_columns(), ``h``: the Health, ``est``
        the monitor's estimator: its ``meas`` (the frames' values), ``T_L`` and ``bridged``; None: the
        Feedback is the frames' values, nothing bridged)."""
        if est is None:
            meas, est_T_L, bridged, adapt = fb, NAN, 0.0, NO_ADAPT
        else:
            meas, est_T_L, bridged, adapt = est.meas, est.T_L, float(est.bridged), est.adapt_row
        w_m, w_f = meas.w_m, meas.w_f
        s = self._a * (w_f - w_m)  # slip w_f - w_o by Willis (as physics())
        phys = self.terms.of(w_m, w_f, meas.tau_m, meas.i_clutch, s, T_L)
        values = self._row(t, cycle, w_ref, T_L, cmd, fb, h, tau_out, i_out, state, fault, late, t_read, t_update,
                           t_write, overruns, meas, est_T_L, bridged, heat, adapt, phys, s)
        if self.extra is not None:
            values = values + tuple(self.extra())
        self.sink.row(values)
