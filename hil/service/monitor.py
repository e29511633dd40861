"""What the controller knows of the drive from the bus, and the checks on it.

``FeedbackMonitor`` owns the latest good frame of each feedback message (MotorFb, EncoderFb, ClutchFb:
the link hands them in, ``route``), when each was last fresh, the recent E2E failures and the Willis
residual count. Once per cycle ``observe(cycle)`` returns the cycle's two products:

* ``Health``, one immutable snapshot of every check (each "" when all is well or one line naming the
  cause), the drivers' reported states and the messages' ages: what the fault policy
  (``hil.service.safety``) judges; which check trips which fault, and when, is decided there, not here;
* the typed ``Feedback`` the strategy gets (speeds, coil current, delivered torque, each value's age).
  It comes from the monitor's ``estimator`` (``hil.service.estimator``, ``service.estimator.kind``): a
  Kalman filter on hil.model (a prediction with the commands sent, ``commanded``, corrected by the three
  encoders; it also bridges missing frames), the frames' values bridged by it, or the latest good values
  held (``Held``, the default of a monitor built alone): the same call, other numbers.

Pure bookkeeping: no I/O, no clock (cycles count time).

Freshness: a control-cycle message (MotorFb, EncoderFb) goes stale after ``watchdog.stale_timeout``
seconds without a good frame; a slower one (ClutchFb, SupervisorRef) after the longer of that and
``can.timeout_cycles`` of its own DBC period; ``can.timeouts`` overrides either per message (the limits
in cycles: ``hil.service.limits.Limits``, given or built from the config).

The supervisor (``supervisor="watch"`` or ``"hold"``: `hil run --supervisor`) is not feedback: INIT does not
wait for it and its silence is never ``stale``. Its freshness is ``supervisor_silent``; with ``"watch"``
``Health.supervisor`` names a silent supervisor, which only the policy in RUNNING acts on.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from typing import Any, Callable, NamedTuple

from hil.config import Config
from hil.control.types import Feedback
from hil.model import Params
from hil.protocol.messages import ClutchFb, ClutchMode, DriverState, EncoderFb, EncoderStatus, MotorFb, MotorMode
from hil.service.estimator import Held
from hil.service.limits import FEEDBACK, Limits
from hil.settings.service import WatchdogConfig

log = logging.getLogger("hil.service")

E2E_KINDS = frozenset(("crc", "counter_repeat", "counter_jump", "wrong_length", "out_of_range"))
NEVER = 10 ** 9  # the age of a message never received (cycles)
NAN = math.nan
UP = (DriverState.READY, DriverState.ENABLED)  # a driver INIT may go READY with
FAULT, ENC_OK = DriverState.FAULT, EncoderStatus.OK  # the hot path's members, looked up once


class Health(NamedTuple):
    """One cycle's checks of the drive as seen from the bus (immutable; "" = all well, else the cause)."""

    cycle: int
    e2e: str  # e2e_errors bad frames within e2e_window_s, or can.e2e_fault_threshold in a row
    stale: str  # a watched message missing for its limit (or never received)
    driver: str  # a driver in FAULT, the encoder node not OK, a measurement not available
    willis: str  # the Willis residual beyond tolerance for willis_cycles cycles
    willis_off: bool  # the residual is beyond tolerance this cycle
    not_ready: str  # why INIT cannot go to READY yet
    motor_state: DriverState | None  # as the latest frames report (None: no frame yet)
    clutch_state: DriverState | None
    encoder_status: EncoderStatus | None
    in_fault: tuple[str, ...]  # the drivers reporting FAULT: "MotorDriver", "ClutchDriver"
    w_m: float  # the latest MotorFb's speed (nan: none), rad/s: the overspeed check's input
    age_motor: int  # cycles since the last good frame of MotorFb, EncoderFb, ClutchFb (NEVER: none yet)
    age_encoder: int
    age_clutch: int
    fresh_motor: int  # the cycle of the last good MotorFb / ClutchFb (0 before the first)
    fresh_clutch: int
    e2e_failures: int  # frames refused for an E2E reason so far
    supervisor: str = ""  # a watched supervisor silent for its timeout (or never heard): the cause, else ""

    def fresh_since(self, cycle: int) -> bool:
        """Every driver frame (MotorFb, ClutchFb) came after ``cycle``."""
        return self.fresh_motor > cycle and self.fresh_clutch > cycle


_tuple_new = tuple.__new__
LastGood = Held  # the estimator without a model: the latest good frames' values held (its former name)


class Watch:
    """Freshness of one received message: the cycle of its last good frame."""

    __slots__ = ("name", "limit", "seconds", "new", "fresh_cycle", "heard")

    def __init__(self, name: str, limit: int, seconds: float = math.nan):
        self.name = name
        self.limit = limit  # cycles without a good frame that make it stale
        self.seconds = seconds  # the limit as configured, s
        self.new = False  # a good frame came since the last cycle
        self.fresh_cycle = 0  # cycle of the last good frame (valid once heard)
        self.heard = False


class FeedbackMonitor:
    """The latest good feedback frames and their freshness, E2E failures in a window, Willis residual."""

    def __init__(self, cfg: Config, p: Params, wd: WatchdogConfig, codec, receiver, period: float,
                 supervisor: str | None = None, limits: Limits | None = None, estimator: Any = None):
        self.wd = wd
        self.willis_cycles, self.willis_tolerance = wd.willis_cycles, wd.willis_tolerance  # a frozen config's
        self.rx = receiver
        self.a, self.b = p.a, p.b  # Willis: w_o = a w_m + b w_f
        if limits is None or not limits.stale:
            limits = Limits.from_config(cfg, period, codec)
        self.e2e_window = limits.e2e_window_cycles  # cycles
        self.period = period
        stale = {s.name: s for s in limits.stale}
        self.watch: dict[str, Watch] = {n: Watch(n, stale[n].cycles, stale[n].seconds) for n in FEEDBACK}
        self.watches = tuple(self.watch.values())
        if supervisor not in (None, "watch", "hold"):
            raise ValueError(f"supervisor {supervisor!r}: must be None, 'watch' or 'hold'")
        # the supervisor's freshness, apart from the feedback's (None: no supervisor, its frames never come)
        sup = stale["SupervisorRef"]
        self.w_supervisor = Watch(sup.name, sup.cycles, sup.seconds) if supervisor else None
        self.supervisor_watched = supervisor == "watch"
        self.w_motor, self.w_encoder, self.w_clutch = (self.watch[n] for n in FEEDBACK)
        self.mfb: MotorFb | None = None
        self.efb: EncoderFb | None = None
        self.cfb: ClutchFb | None = None
        # cycles of the latest E2E failures: e2e_errors of them decide the window rule (bounded memory)
        self.e2e_recent: deque[int] = deque(maxlen=max(1, wd.e2e_errors))
        self.e2e_failures = 0
        self.willis_count = 0
        self.heard_all = False  # every watched message heard at least once
        self.cycle = -1  # the last cycle refreshed (a frame refused now counts for the next one)
        # latest frames -> the strategies' Feedback (the estimator's seam; hil.service.estimator)
        self.estimator = estimator if estimator is not None else Held(period)
        self._route = {MotorFb: self.take_motor, EncoderFb: self.take_encoder, ClutchFb: self.take_clutch}

    # --- the latest frames (from the link) -----------------------------------------------------------

    def take_motor(self, frame: MotorFb) -> None:
        self.mfb = frame
        self.w_motor.new = True

    def take_encoder(self, frame: EncoderFb) -> None:
        self.efb = frame
        self.w_encoder.new = True

    def take_clutch(self, frame: ClutchFb) -> None:
        self.cfb = frame
        self.w_clutch.new = True

    def take_supervisor(self, frame: Any) -> None:
        """A good SupervisorRef (its content is the reference source's): fresh."""
        w = self.w_supervisor
        if w is not None:
            w.new = True

    def take(self, frame: Any) -> None:
        """Any feedback frame (MotorFb, EncoderFb, ClutchFb)."""
        self._route[frame.__class__](frame)

    def route(self) -> dict[type, Callable[[Any], None]]:
        """Where the link hands each good feedback payload."""
        return dict(self._route)

    # --- once per cycle -------------------------------------------------------------------------------

    def observe(self, cycle: int) -> tuple[Health, Feedback]:
        """The cycle's freshness and Willis count, then its Health and the strategies' Feedback."""
        self.refresh(cycle)
        residual = self.willis_residual()
        self.willis_count = self.willis_count + 1 if residual else 0
        return self.health(cycle, residual), self.estimator.feedback(self, cycle)

    def feedback(self, cycle: int) -> Feedback:
        """The strategies' Feedback at ``cycle`` from the latest frames (the estimator's)."""
        return self.estimator.feedback(self, cycle)

    def commanded(self, motor_mode: MotorMode, clutch_mode: ClutchMode, tau: float, i: float) -> None:
        """The DriveCmd the link just sent: the estimator's prediction over the coming period acts on it."""
        self.estimator.commanded(motor_mode, clutch_mode, tau, i)

    def health(self, cycle: int, residual: float | None = None) -> Health:
        """The checks at ``cycle`` on the latest frames (no bookkeeping: may be asked again); ``residual``:
        this cycle's Willis residual when already known."""
        m, e, c = self.mfb, self.efb, self.cfb
        stale = self.stale(cycle)
        driver = self.driver_cause()
        if residual is None:
            residual = self.willis_residual()
        e2e = self.e2e_cause(cycle) if self.e2e_recent else ""  # no recent failure: no E2E cause
        willis = self.willis_cause() if self.willis_count >= self.willis_cycles else ""
        sup = self.supervisor_cause(cycle) if self.supervisor_watched else ""
        in_fault = tuple(self.drivers_in_fault()) if driver else ()  # no cause: no driver in FAULT
        wm, we, wc = self.w_motor, self.w_encoder, self.w_clutch
        # Health's own __new__ in one call (as namedtuple's _make): every field given, in its order
        if self.heard_all and m is not None and e is not None and c is not None:
            # the hot path: every message heard (each age from its last good frame)
            ms, cs = m.motor_state, c.clutch_state
            not_ready = stale if not driver and ms in UP and cs in UP else self._not_ready(stale, driver)
            fm, fc = wm.fresh_cycle, wc.fresh_cycle
            return _tuple_new(Health, (cycle, e2e, stale, driver, willis, bool(residual), not_ready, ms, cs,
                                       e.encoder_status, in_fault, m.w_m, cycle - fm, cycle - we.fresh_cycle,
                                       cycle - fc, fm, fc, self.e2e_failures, sup))
        ms = m.motor_state if m is not None else None
        cs = c.clutch_state if c is not None else None
        return _tuple_new(Health, (cycle, e2e, stale, driver, willis, bool(residual), self._not_ready(stale, driver),
                          ms, cs, e.encoder_status if e is not None else None, in_fault,
                          m.w_m if m is not None else NAN,
                          cycle - wm.fresh_cycle if wm.heard else NEVER, cycle - we.fresh_cycle if we.heard else NEVER,
                          cycle - wc.fresh_cycle if wc.heard else NEVER, wm.fresh_cycle, wc.fresh_cycle,
                          self.e2e_failures, sup))

    # --- bookkeeping ---------------------------------------------------------------------------------

    def bad_frame(self, failure, cycle: int | None = None) -> None:
        """A frame the receiver refused (``failure``: its FrameFailure); E2E kinds count, at ``cycle``
        (default: the coming one, the last refreshed + 1)."""
        if cycle is None:
            cycle = self.cycle + 1
        if failure is not None and failure.kind in E2E_KINDS:
            self.e2e_failures += 1
            self.e2e_recent.append(cycle)
            if self.e2e_failures == 1 or self.e2e_failures % 1000 == 0:
                log.warning("E2E: %s %s %s (%d bad frames so far)", failure.frame, failure.kind, failure.detail,
                            self.e2e_failures)

    def refresh(self, cycle: int) -> None:
        """Note which watched messages had a good frame since the last cycle (fresh at ``cycle``)."""
        self.cycle = cycle
        ws = self.w_supervisor
        if ws is not None and ws.new:
            ws.new = False
            ws.fresh_cycle = cycle
            ws.heard = True
        for w in self.watches:
            if w.new:
                w.new = False
                w.fresh_cycle = cycle
                if not w.heard:
                    w.heard = True
                    self.heard_all = all(x.heard for x in self.watches)

    def age(self, name: str, cycle: int) -> int:
        """Cycles since the last good frame of ``name`` (NEVER when none came yet)."""
        w = self.watch[name]
        return cycle - w.fresh_cycle if w.heard else NEVER

    def count_willis(self) -> None:
        """Once per cycle, in every state (so a reset sees the present residual)."""
        self.willis_count = self.willis_count + 1 if self.willis_residual() else 0

    def clear_after_reset(self) -> None:
        self.e2e_recent.clear()
        self.willis_count = 0

    def fresh_since(self, cycle: int) -> bool:
        """Every driver frame (MotorFb, ClutchFb) came after ``cycle``."""
        w = self.watch
        return w["MotorFb"].fresh_cycle > cycle and w["ClutchFb"].fresh_cycle > cycle

    def supervisor_silent(self, cycle: int) -> bool:
        """The supervisor (with one) never heard, or silent for its timeout at ``cycle``."""
        w = self.w_supervisor
        return w is not None and (not w.heard or cycle - w.fresh_cycle >= w.limit)

    # --- checks: "" or the cause ---------------------------------------------------------------------

    def supervisor_cause(self, cycle: int) -> str:
        w = self.w_supervisor
        if w is None or not self.supervisor_silent(cycle):
            return ""
        if not w.heard:
            return "SupervisorRef never received"
        return f"SupervisorRef missing for {cycle - w.fresh_cycle} cycles (limit {w.limit})"

    def stale(self, cycle: int) -> str:
        for w in self.watches:
            if not w.heard or cycle - w.fresh_cycle >= w.limit:
                break
        else:
            return ""  # the hot path: every message fresh
        out = []
        for w in self.watches:
            if not w.heard:
                out.append(f"{w.name} never received")
            elif cycle - w.fresh_cycle >= w.limit:
                age = cycle - w.fresh_cycle
                out.append(f"{w.name} missing for {age * self.period * 1e3:.0f} ms ({age} cycles; limit "
                           f"{w.seconds * 1e3:g} ms)")
        return "; ".join(out)

    def e2e_cause(self, cycle: int) -> str:
        q = self.e2e_recent
        lo = cycle - self.e2e_window + 1
        while q and q[0] < lo:
            q.popleft()
        if not q:
            return ""
        if len(q) >= self.wd.e2e_errors:
            return (f"{len(q)} bad frames within {self.e2e_window} cycles ({self.wd.e2e_window_s:g} s, "
                    f"limit {self.wd.e2e_errors})")
        bad = self.rx.faulted()
        if bad:
            return f"{', '.join(bad)}: {self.rx.fault_threshold} bad frames in a row (can.e2e_fault_threshold)"
        return ""

    def driver_cause(self) -> str:
        """A driver in FAULT, the encoder node not OK, a measurement not available."""
        m, e, c = self.mfb, self.efb, self.cfb
        if (m is not None and m.motor_state != FAULT and m.w_m == m.w_m
                and c is not None and c.clutch_state != FAULT and c.i_clutch == c.i_clutch
                and e is not None and e.encoder_status == ENC_OK and e.w_f == e.w_f and e.w_o == e.w_o):
            return ""  # the hot path: all present and healthy
        out = []
        if m is not None:
            if m.motor_state == DriverState.FAULT:
                out.append(f"MotorDriver FAULT ({m.motor_fault.name})")
            elif m.w_m != m.w_m:
                out.append("MotorFb w_m not available")
        if c is not None:
            if c.clutch_state == DriverState.FAULT:
                out.append(f"ClutchDriver FAULT ({c.clutch_fault.name})")
            elif c.i_clutch != c.i_clutch:
                out.append("ClutchFb i_clutch not available")
        if e is not None:
            if e.encoder_status != EncoderStatus.OK:
                out.append(f"Encoder {e.encoder_status.name}")
            elif e.w_f != e.w_f or e.w_o != e.w_o:
                out.append("EncoderFb speed not available")
        return "; ".join(out)

    def willis_residual(self) -> float:
        """w_o - (a w_m + b w_f) when beyond watchdog.willis_tolerance + 2 % of |w_o|, else 0 (rad/s)."""
        m, e = self.mfb, self.efb
        if m is None or e is None:
            return 0.0
        r = e.w_o - (self.a * m.w_m + self.b * e.w_f)
        if r != r:
            return 0.0
        lim = self.willis_tolerance + 0.02 * abs(e.w_o)
        return r if abs(r) > lim else 0.0

    def willis_cause(self) -> str:
        if self.willis_count < self.wd.willis_cycles:
            return ""
        m, e = self.mfb, self.efb
        return (f"w_o = {e.w_o:.2f} rad/s but a w_m + b w_f = {self.a * m.w_m + self.b * e.w_f:.2f} rad/s for "
                f"{self.willis_count} cycles (tolerance {self.wd.willis_tolerance:g} rad/s + 2 %)")

    def drivers_in_fault(self) -> list[str]:
        out = []
        if self.mfb is not None and self.mfb.motor_state == DriverState.FAULT:
            out.append("MotorDriver")
        if self.cfb is not None and self.cfb.clutch_state == DriverState.FAULT:
            out.append("ClutchDriver")
        return out

    def not_ready(self, cycle: int) -> str:
        """Why INIT cannot go to READY: a message not heard yet, a driver fault, a driver not READY."""
        return self._not_ready(self.stale(cycle), self.driver_cause())

    def _not_ready(self, stale: str, driver: str) -> str:
        missing = [w.name for w in self.watches if not w.heard]
        if missing:
            return "not heard from " + ", ".join(missing)
        if driver:
            return driver
        m, c = self.mfb, self.cfb
        waiting = []
        if m.motor_state not in (DriverState.READY, DriverState.ENABLED):
            waiting.append(f"MotorDriver {m.motor_state.name}")
        if c.clutch_state not in (DriverState.READY, DriverState.ENABLED):
            waiting.append(f"ClutchDriver {c.clutch_state.name}")
        if waiting:
            return ", ".join(waiting)
        return stale
