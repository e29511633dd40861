"""What the controller knows of the drive from the bus, and the checks on it.

``FeedbackMonitor`` holds the latest good frame of each feedback message (MotorFb, EncoderFb, ClutchFb),
when each was last fresh, the recent E2E failures and the Willis residual count. Every check returns ""
when all is well or one line naming the cause; which check trips which fault, and when, is the service's
policy (``Service._monitor``), not decided here. Pure bookkeeping: no I/O, no clock (cycles count time).

Freshness: a control-cycle message (MotorFb, EncoderFb) goes stale after ``watchdog.stale_cycles``
cycles without a good frame; a slower one (ClutchFb, SupervisorRef) after the longer of that and
``can.timeout_cycles`` of its own DBC period; ``can.timeouts`` overrides either per message.
"""

from __future__ import annotations

import logging
import math
from collections import deque

from hil.config import Config
from hil.model import Params
from hil.protocol.messages import ClutchFb, DriverState, EncoderFb, EncoderStatus, MotorFb, SupervisorRef
from hil.settings.service import WatchdogConfig

log = logging.getLogger("hil.service")

FEEDBACK = ("MotorFb", "EncoderFb", "ClutchFb")
E2E_KINDS = frozenset(("crc", "counter_repeat", "counter_jump", "wrong_length", "out_of_range"))
NEVER = 10 ** 9  # the age of a message never received (cycles)


class Watch:
    """Freshness of one received message: the cycle of its last good frame."""

    __slots__ = ("name", "limit", "ok", "fresh_cycle", "heard")

    def __init__(self, name: str, limit: int):
        self.name = name
        self.limit = limit  # cycles without a good frame that make it stale
        self.ok = 0  # Receiver.ok_count at the last cycle
        self.fresh_cycle = 0  # cycle of the last good frame (valid once heard)
        self.heard = False


class FeedbackMonitor:
    """The latest good feedback frames and their freshness, E2E failures in a window, Willis residual."""

    def __init__(self, cfg: Config, p: Params, wd: WatchdogConfig, codec, receiver, period: float,
                 supervisor: bool = False):
        self.wd = wd
        self.rx = receiver
        self.a, self.b = p.a, p.b  # Willis: w_o = a w_m + b w_f
        overrides = dict(cfg.can.timeouts)
        self.watch: dict[str, Watch] = {}
        for name in FEEDBACK + (("SupervisorRef",) if supervisor else ()):
            spec = codec.spec(name)
            if name in overrides:
                seconds = overrides[name]
            elif spec.control_cycle:
                seconds = wd.stale_cycles * period
            else:
                seconds = max(wd.stale_cycles * period, cfg.can.timeout(spec, period))
            self.watch[name] = Watch(name, max(1, int(math.ceil(seconds / period - 1e-9))))
        self.watches = tuple(self.watch.values())
        self.mfb: MotorFb | None = None
        self.efb: EncoderFb | None = None
        self.cfb: ClutchFb | None = None
        self.sref: SupervisorRef | None = None
        # cycles of the latest E2E failures: e2e_errors of them decide the window rule (bounded memory)
        self.e2e_recent: deque[int] = deque(maxlen=max(1, wd.e2e_errors))
        self.e2e_failures = 0
        self.willis_count = 0

    # --- bookkeeping ---------------------------------------------------------------------------------

    def bad_frame(self, cycle: int, failure) -> None:
        """A frame the receiver refused (``failure``: its FrameFailure); E2E kinds count, at ``cycle``."""
        if failure is not None and failure.kind in E2E_KINDS:
            self.e2e_failures += 1
            self.e2e_recent.append(cycle)
            if self.e2e_failures == 1 or self.e2e_failures % 1000 == 0:
                log.warning("E2E: %s %s %s (%d bad frames so far)", failure.frame, failure.kind, failure.detail,
                            self.e2e_failures)

    def refresh(self, cycle: int) -> None:
        """Note which watched messages had a good frame since the last cycle (fresh at ``cycle``)."""
        ok_count = self.rx.ok_count
        for w in self.watches:
            n = ok_count(w.name)
            if n != w.ok:
                w.ok = n
                w.fresh_cycle = cycle
                w.heard = True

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

    # --- checks: "" or the cause ---------------------------------------------------------------------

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
                out.append(f"{w.name} missing for {cycle - w.fresh_cycle} cycles (limit {w.limit})")
        return "; ".join(out)

    def e2e_cause(self, cycle: int) -> str:
        q = self.e2e_recent
        lo = cycle - self.wd.e2e_window + 1
        while q and q[0] < lo:
            q.popleft()
        if not q:
            return ""
        if len(q) >= self.wd.e2e_errors:
            return f"{len(q)} bad frames within {self.wd.e2e_window} cycles (limit {self.wd.e2e_errors})"
        bad = self.rx.faulted()
        if bad:
            return f"{', '.join(bad)}: {self.rx.fault_threshold} bad frames in a row (can.e2e_fault_threshold)"
        return ""

    def driver_cause(self) -> str:
        """A driver in FAULT, the encoder node not OK, a measurement not available."""
        m, e, c = self.mfb, self.efb, self.cfb
        if (m is not None and m.motor_state != DriverState.FAULT and m.w_m == m.w_m
                and c is not None and c.clutch_state != DriverState.FAULT and c.i_clutch == c.i_clutch
                and e is not None and e.encoder_status == EncoderStatus.OK and e.w_f == e.w_f and e.w_o == e.w_o):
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
        lim = self.wd.willis_tolerance + 0.02 * abs(e.w_o)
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
        missing = [w.name for w in self.watches if not w.heard]
        if missing:
            return "not heard from " + ", ".join(missing)
        cause = self.driver_cause()
        if cause:
            return cause
        m, c = self.mfb, self.cfb
        waiting = []
        if m.motor_state not in (DriverState.READY, DriverState.ENABLED):
            waiting.append(f"MotorDriver {m.motor_state.name}")
        if c.clutch_state not in (DriverState.READY, DriverState.ENABLED):
            waiting.append(f"ClutchDriver {c.clutch_state.name}")
        if waiting:
            return ", ".join(waiting)
        return self.stale(cycle)
