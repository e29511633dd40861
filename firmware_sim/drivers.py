"""Firmware of the motor driver, the clutch driver and the encoder node: pure state machines, SI units.

No I/O and no clock: the virtual hardware hands each node the frames it received (already E2E-checked
by the codec) with the simulated time, asks it for its setpoint before a plant period, gives it its
measurements after the period, and asks it for its feedback payload.

State machine of both drivers (CiA 402-like, requests from the StateRequest frame)::

    DISABLED --READY--> READY --ENABLE--> ENABLED          (ENABLE from DISABLED is refused)
    READY/ENABLED --DISABLE--> DISABLED,  ENABLED --READY--> READY
    any --fault--> FAULT (latched; no torque / the configured clutch reaction)
    FAULT --FAULT_RESET edge, every cause gone--> DISABLED  (else stays FAULT, the reset is refused)

The command watchdog is armed in ENABLED: no valid DriveCmd for ``watchdog_timeout`` (counted from the
last one, or from the enable) latches CMD_TIMEOUT. Frames addressed to the drivers that fail their
E2E check count against ``e2e_errors`` within ``e2e_window`` (E2E fault). What "cause gone" means per
fault: CMD_TIMEOUT: a valid DriveCmd within the timeout; E2E: no bad frame within the window;
OVERSPEED: speed estimate back under the trip; OVERCURRENT: current under the trip; OVERTEMP: coil
temperature below limit - hysteresis; ENCODER: signal back; OPEN_COIL: coil connected again (the
driver's resistance test); injected faults: the injection window over.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import IntEnum

from firmware_sim.encoder import Encoder
from hil.settings.drivers import ClutchDriverConfig, MotorDriverConfig
from hil.config import ClutchConfig, MotorConfig
from hil.protocol.messages import (
    ClutchFault,
    ClutchFb,
    ClutchMode,
    DriveCmd,
    DriverRequest,
    DriverState,
    EncoderFb,
    EncoderStatus,
    MotorFault,
    MotorFb,
    MotorMode,
)

EPS_T = 1e-9  # s, tolerance of time comparisons (times are k * period)
NAN = math.nan
# the members the per-period paths compare with, as globals: a member looked up on its enum class costs
# about 75 ns (EnumType), a global 15
_ENABLED, _FAULT = DriverState.ENABLED, DriverState.FAULT
_TORQUE = MotorMode.TORQUE
_CURRENT, _HOLD = ClutchMode.CURRENT, ClutchMode.HOLD
_MOTOR_OK, _CLUTCH_OK = MotorFault.NONE, ClutchFault.NONE
_ENCODER_OK = EncoderStatus.OK


@dataclass(frozen=True)
class Transition:
    """One state change of a node (or a refused request: old == new), with its reason."""

    t: float
    node: str
    old: str
    new: str
    reason: str
    fault: str = "NONE"

    def line(self) -> str:
        change = f"{self.old} -> {self.new}" if self.old != self.new else f"stays {self.new}"
        return f"t={self.t:.4f} s {self.node}: {change} ({self.reason})"


Listener = Callable[[Transition], None]


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v  # nan compares false: passes as nan


class DriverCore:
    """State machine, command watchdog, E2E failure window and fault latching shared by both drivers."""

    node = "Driver"
    faults: type[IntEnum] = MotorFault
    COMM_FAULTS: tuple[int, ...] = ()

    def __init__(self, period: float, watchdog_timeout: float, e2e_errors: int, e2e_window: float,
                 listener: Listener | None = None):
        self.period = period
        self.watchdog_timeout = watchdog_timeout
        self.e2e_errors = e2e_errors
        self.e2e_window = e2e_window
        self.listener = listener
        self.transitions: list[Transition] = []
        self._boot_state()

    # --- lifecycle ---------------------------------------------------------------------------------
    def _boot_state(self) -> None:
        self.state = DriverState.DISABLED
        self.fault = self.faults.NONE
        self.powered = True
        self.cmd: DriveCmd | None = None
        self.t_cmd = -math.inf  # time of the last valid DriveCmd
        self.t_enabled = -math.inf
        self.last_request = DriverRequest.NONE
        self._bad: deque[float] = deque()

    def power_off(self, t: float) -> None:
        """The node loses power: no output, frames ignored, until ``boot``."""
        if self.powered:
            self._emit(t, self.state.name, "OFF", "power lost")
        self.powered = False

    def boot(self, t: float) -> None:
        """Power-up: DISABLED, no fault, no history."""
        self._boot_state()
        self._emit(t, "OFF", self.state.name, "boot")

    # --- inputs (frames already E2E-checked) -------------------------------------------------------
    def on_request(self, request: DriverRequest, t: float) -> None:
        if not self.powered:
            return
        previous, self.last_request = self.last_request, request
        s = self.state
        if request == DriverRequest.FAULT_RESET:
            if previous != DriverRequest.FAULT_RESET and s == DriverState.FAULT:
                self._try_reset(t)
            return
        if s == DriverState.FAULT or request == DriverRequest.NONE:
            return
        if request == DriverRequest.DISABLE:
            if s != DriverState.DISABLED:
                self._set(DriverState.DISABLED, t, "request DISABLE")
        elif request == DriverRequest.READY:
            if s != DriverState.READY:
                self._set(DriverState.READY, t, "request READY")
        elif request == DriverRequest.ENABLE:
            if s == DriverState.READY:
                why = self._enable_refusal()
                if why:
                    self._emit(t, s.name, s.name, f"request ENABLE refused: {why}")
                else:
                    self.t_enabled = t
                    self._set(DriverState.ENABLED, t, "request ENABLE")
            elif s == DriverState.DISABLED:
                self._emit(t, s.name, s.name, "request ENABLE refused: request READY first")

    def on_command(self, cmd: DriveCmd, t: float) -> None:
        if self.powered:
            self.cmd = cmd
            self.t_cmd = t

    def on_bad_frame(self, t: float) -> None:
        """A frame addressed to this driver failed its E2E check (CRC, counter, length, range)."""
        if self.powered:
            self._bad.append(t)

    # --- checks ------------------------------------------------------------------------------------
    def _enable_refusal(self) -> str:
        return ""

    def _hw_causes(self, t: float, clearing: bool) -> list[tuple[int, str]]:
        """Hardware fault conditions now; ``clearing``: the (hysteresis) criteria of a latched fault."""
        return []

    def _bad_count(self, t: float) -> int:
        bad = self._bad
        if not bad:
            return 0
        while bad and bad[0] <= t - self.e2e_window + EPS_T:
            bad.popleft()
        return len(bad)

    def check(self, t: float) -> None:
        """Once per period after the measurements: latch the first fault condition."""
        state = self.state
        if not self.powered or state == _FAULT:
            return
        causes = self._hw_causes(t, False)
        n_bad = self._bad_count(t) if self._bad else 0
        if n_bad >= self.e2e_errors:
            causes.append((self.faults.E2E, f"{n_bad} bad frames within {self.e2e_window:g} s"))
        if state == _ENABLED:
            t_cmd, t_enabled = self.t_cmd, self.t_enabled
            since = t - (t_cmd if t_cmd >= t_enabled else t_enabled)
            if since >= self.watchdog_timeout - EPS_T:
                why = f"no valid DriveCmd for {since * 1e3:.1f} ms (timeout {self.watchdog_timeout * 1e3:g} ms)"
                causes.append((self.faults.CMD_TIMEOUT, why))
        if causes:
            self._trip(causes[0][0], causes[0][1], t)

    def _trip(self, code: int, reason: str, t: float) -> None:
        self.fault = self.faults(code)
        self._set(DriverState.FAULT, t, f"fault {self.fault.name}: {reason}")

    def _still_present(self, t: float) -> list[tuple[int, str]]:
        """The causes that block a reset: the latched fault's own (strict 'gone' criteria) and any
        other fault condition present now."""
        out = []
        f = self.fault
        if f == self.faults.CMD_TIMEOUT and t - self.t_cmd >= self.watchdog_timeout - EPS_T:
            out.append((f, "still no valid DriveCmd"))
        n_bad = self._bad_count(t)
        if (f == self.faults.E2E and n_bad > 0) or n_bad >= self.e2e_errors:
            out.append((self.faults.E2E, f"{n_bad} bad frames within {self.e2e_window:g} s"))
        for code, why in self._hw_causes(t, True):
            if code == f or code not in (c for c, _ in out):
                out.append((code, why))
        return out

    def _try_reset(self, t: float) -> None:
        present = self._still_present(t)
        if present:
            code, why = present[0]
            self.fault = self.faults(code)
            self._emit(t, "FAULT", "FAULT", f"FAULT_RESET refused: {self.fault.name}: {why}")
            return
        old = self.fault
        self.fault = self.faults.NONE
        self._set(DriverState.DISABLED, t, f"FAULT_RESET, {old.name} cleared")

    # --- transitions -------------------------------------------------------------------------------
    def _set(self, new: DriverState, t: float, reason: str) -> None:
        old = self.state
        self.state = new
        self._emit(t, old.name, new.name, reason)

    def _emit(self, t: float, old: str, new: str, reason: str) -> None:
        tr = Transition(t, self.node, old, new, reason, self.fault.name)
        self.transitions.append(tr)
        if self.listener is not None:
            self.listener(tr)


class MotorDriver(DriverCore):
    """Torque-mode inverter: the setpoint goes to the plant's current loop (hil.model models its lag and
    the torque/power limits); the driver adds the speed limit, the watchdog and the protections."""

    node = "MotorDriver"
    faults = MotorFault

    def __init__(self, motor: MotorConfig, drv: MotorDriverConfig, period: float, listener: Listener | None = None,
                 w_range: float = math.inf, tau_range: float = math.inf):
        self.motor = motor
        self.drv = drv
        self.encoder = Encoder(motor.encoder_cpr, period, drv.speed_window, drv.speed_estimator, drv.pll_bandwidth)
        self.w = NAN  # speed estimate, rad/s
        self.tau = 0.0  # delivered torque, N m
        self.injected: tuple[int, ...] = ()
        self.encoder_lost = False
        self.w_trip = drv.overspeed * motor.speed_max
        self._tau_max, self._w_max = motor.torque_max, motor.speed_max  # (torque_setpoint's, every period)
        self.tau_trip = drv.overcurrent * motor.torque_max  # = overcurrent * (torque_max / K_t) A, times K_t
        self.band = drv.speed_limit_band * motor.speed_max
        self.w_range, self.tau_range = w_range, tau_range
        super().__init__(period, drv.watchdog_timeout, drv.e2e_errors, drv.e2e_window, listener)

    def boot(self, t: float) -> None:
        super().boot(t)
        self.encoder.clear()
        self.w = NAN
        self.tau = 0.0

    def _enable_refusal(self) -> str:
        return "" if self.encoder.valid else "encoder not ready"

    @property
    def current(self) -> float:
        """Motor phase current (torque-producing), A."""
        return self.tau / self.motor.torque_constant

    def torque_setpoint(self) -> float:
        """The torque demand passed to the current loop for the next period."""
        cmd = self.cmd
        if not self.powered or self.state != _ENABLED or cmd is None or cmd.motor_mode != _TORQUE:
            return 0.0
        tau = cmd.tau_m_cmd
        if tau != tau:  # nan
            return 0.0
        tau_max = self._tau_max
        tau = -tau_max if tau < -tau_max else tau_max if tau > tau_max else tau
        w = self.w
        if tau * w > 0.0:  # driving the rotor faster: fold back to 0 at speed_max
            room = (self._w_max - abs(w)) / self.band
            tau *= 0.0 if room <= 0.0 else room if room < 1.0 else 1.0  # (min(1.0, room), nan: 1.0)
        return tau

    def measure(self, t: float, theta: float, tau: float, *, stuck: bool = False, lost: bool = False,
                injected: tuple[int, ...] = ()) -> None:
        """Read the encoder and the current sensor at the end of a period, then check the protections."""
        if not self.powered:
            return
        enc = self.encoder
        enc.stuck = stuck
        w = enc.sample(theta)
        self.encoder_lost = lost
        self.w = NAN if lost else w
        self.tau = tau
        self.injected = injected
        state = self.state
        if state == _FAULT:  # (check's first test: a latched fault is not checked again)
            return
        if not (injected or lost or self._bad or abs(w) > self.w_trip or abs(tau) > self.tau_trip):
            # no cause _hw_causes would find, no bad frame: only check's watchdog is left (the hot path, inline)
            if state != _ENABLED:
                return
            t_cmd, t_enabled = self.t_cmd, self.t_enabled
            if not t - (t_cmd if t_cmd >= t_enabled else t_enabled) >= self.watchdog_timeout - EPS_T:
                return
        self.check(t)

    def _hw_causes(self, t: float, clearing: bool) -> list[tuple[int, str]]:
        if not (self.injected or self.encoder_lost or abs(self.w) > self.w_trip or abs(self.tau) > self.tau_trip):
            return []  # the hot path: nothing wrong
        out = []
        for code in self.injected:
            out.append((code, "injected"))
        if self.encoder_lost:
            out.append((MotorFault.ENCODER, "encoder signal lost"))
        w = self.w
        if not math.isnan(w) and abs(w) > self.w_trip:
            out.append((MotorFault.OVERSPEED, f"|w_m| = {abs(w):.1f} rad/s > {self.w_trip:.1f}"))
        if abs(self.tau) > self.tau_trip:
            i_trip = self.tau_trip / self.motor.torque_constant
            out.append((MotorFault.OVERCURRENT, f"|i| = {abs(self.current):.2f} A > {i_trip:.2f} A"))
        return out

    def feedback(self) -> MotorFb:
        state = self.state
        w, r = self.w, self.w_range
        tau, rt = self.tau, self.tau_range
        # _clip inline (twice a period)
        return MotorFb(state, -r if w < -r else r if w > r else w, -rt if tau < -rt else rt if tau > rt else tau,
                       self.fault if state == _FAULT else _MOTOR_OK)


class ClutchDriver(DriverCore):
    """Coil current driver: the setpoint goes to the plant's coil (hil.model models lag, slew and
    [0, current_max]); the driver adds the modes, the watchdog, the safe reaction and the protections.

    Safe reaction (drivers.clutch.safe_reaction) applies to the communication faults (CMD_TIMEOUT, E2E):
    release = current 0, hold = keep the current measured at the trip. Hardware faults (open coil,
    over-temperature, overcurrent, internal) always release."""

    node = "ClutchDriver"
    faults = ClutchFault
    COMM_FAULTS = (ClutchFault.CMD_TIMEOUT, ClutchFault.E2E)

    def __init__(self, clutch: ClutchConfig, drv: ClutchDriverConfig, period: float,
                 listener: Listener | None = None, i_range: float = math.inf):
        self.clutch = clutch
        self.drv = drv
        self.i_meas = 0.0
        self.i_hold = 0.0
        self.setpoint = 0.0
        self.temperature = drv.thermal.ambient
        self.coil_open = False
        self.injected: tuple[int, ...] = ()
        self._open_timer = 0.0
        th = drv.thermal
        self._heat_w = 1.0 - math.exp(-period / th.time_constant)
        self.i_trip = drv.overcurrent * clutch.current_max
        self._warm = th.limit - th.hysteresis  # (_hw_causes' first test, every period)
        self.i_range = i_range
        super().__init__(period, drv.watchdog_timeout, drv.e2e_errors, drv.e2e_window, listener)

    def boot(self, t: float) -> None:
        super().boot(t)
        self.setpoint = 0.0
        self.i_hold = 0.0
        self._open_timer = 0.0

    def on_command(self, cmd: DriveCmd, t: float) -> None:
        if not self.powered:
            return
        prev = self.cmd
        if cmd.clutch_mode == _HOLD and (prev is None or prev.clutch_mode != _HOLD):
            self.i_hold = self.i_meas
        self.cmd = cmd  # (DriverCore.on_command, inline: every command)
        self.t_cmd = t

    def _trip(self, code: int, reason: str, t: float) -> None:
        self.i_hold = self.i_meas
        super()._trip(code, reason, t)

    def current_setpoint(self) -> float:
        """The coil current setpoint for the next period, A."""
        sp = 0.0
        if self.powered:
            s, cmd = self.state, self.cmd
            if s == _ENABLED and cmd is not None:
                mode = cmd.clutch_mode
                if mode == _CURRENT:
                    i = cmd.i_clutch_cmd
                    i_max = self.clutch.current_max
                    sp = 0.0 if i != i or i <= 0.0 else i_max if i > i_max else i  # nan: 0
                elif mode == _HOLD:
                    sp = self.i_hold
            elif s == _FAULT and self.drv.safe_reaction == "hold" and self.fault in self.COMM_FAULTS:
                sp = self.i_hold
        self.setpoint = sp
        return sp

    def measure(self, t: float, i_meas: float, *, coil_open: bool = False, injected: tuple[int, ...] = ()) -> None:
        """Current sensor at the end of a period; coil heating; protections."""
        if not self.powered:
            return
        self.i_meas = i_meas
        self.coil_open = coil_open
        self.injected = injected
        th = self.drv.thermal
        ratio = i_meas / self.clutch.current_max
        target = th.ambient + th.rise_rated * ratio * ratio
        self.temperature += (target - self.temperature) * self._heat_w
        sp = self.setpoint
        d = self.drv
        if sp >= d.open_coil_min and i_meas < d.open_coil_fraction * sp:
            self._open_timer += self.period
        else:
            self._open_timer = 0.0
        state = self.state
        if state == _FAULT:  # (check's first test)
            return
        if not (injected or coil_open or self._open_timer > 0.0 or i_meas > self.i_trip
                or self.temperature > self._warm or self._bad):
            # no cause _hw_causes would find, no bad frame: only check's watchdog is left (the hot path, inline)
            if state != _ENABLED:
                return
            t_cmd, t_enabled = self.t_cmd, self.t_enabled
            if not t - (t_cmd if t_cmd >= t_enabled else t_enabled) >= self.watchdog_timeout - EPS_T:
                return
        self.check(t)

    def _hw_causes(self, t: float, clearing: bool) -> list[tuple[int, str]]:
        d = self.drv
        if not (self.injected or self.coil_open or self._open_timer > 0.0 or self.i_meas > self.i_trip
                or self.temperature > d.thermal.limit - d.thermal.hysteresis):
            return []  # the hot path: nothing wrong
        out = []
        for code in self.injected:
            out.append((code, "injected"))
        if clearing:
            if self.coil_open:
                out.append((ClutchFault.OPEN_COIL, "coil resistance test: open"))
        elif self._open_timer >= d.open_coil_time - EPS_T:
            why = (f"current {self.i_meas:.3f} A below {d.open_coil_fraction:g} x setpoint {self.setpoint:.3f} A "
                   f"for {self._open_timer * 1e3:.0f} ms")
            out.append((ClutchFault.OPEN_COIL, why))
        limit = d.thermal.limit - (d.thermal.hysteresis if clearing else 0.0)
        if self.temperature > limit:
            out.append((ClutchFault.OVERTEMP, f"coil {self.temperature:.1f} C > {limit:g} C"))
        if self.i_meas > self.i_trip:
            out.append((ClutchFault.OVERCURRENT, f"i = {self.i_meas:.3f} A > {self.i_trip:.3f} A"))
        return out

    def feedback(self) -> ClutchFb:
        fault = self.fault if self.state == _FAULT else _CLUTCH_OK
        return ClutchFb(self.state, _clip(self.i_meas, 0.0, self.i_range), fault)


class EncoderNode:
    """The encoder node of the flywheel (ring, w_f) and the output (carrier, w_o)."""

    node = "Encoder"

    def __init__(self, cpr: int, period: float, window: int, listener: Listener | None = None,
                 w_range: float = math.inf, estimator: str = "m_method", bandwidth: float = 300.0):
        self.enc_f = Encoder(cpr, period, window, estimator, bandwidth)
        self.enc_o = Encoder(cpr, period, window, estimator, bandwidth)
        self.listener = listener
        self.transitions: list[Transition] = []
        self.w_range = w_range
        self.powered = True
        self.status = EncoderStatus.INIT
        self.w_f = NAN
        self.w_o = NAN

    def seed(self, t: float, th_f: float, w_f: float, th_o: float, w_o: float) -> None:
        self.enc_f.seed(th_f, w_f)
        self.enc_o.seed(th_o, w_o)
        self.w_f, self.w_o = self.enc_f.speed, self.enc_o.speed
        self._status(t, EncoderStatus.OK, "running")

    def power_off(self, t: float) -> None:
        if self.powered:
            self._emit(t, self.status.name, "OFF", "power lost")
        self.powered = False

    def boot(self, t: float) -> None:
        self.powered = True
        self.enc_f.clear()
        self.enc_o.clear()
        self.w_f = self.w_o = NAN
        self._emit(t, "OFF", EncoderStatus.INIT.name, "boot")
        self.status = EncoderStatus.INIT

    def measure(self, t: float, th_f: float, th_o: float, *, stuck: Iterable[str] = (),
                lost: Iterable[str] = ()) -> None:
        if not self.powered:
            return
        enc_f, enc_o = self.enc_f, self.enc_o
        enc_f.stuck = "w_f" in stuck
        enc_o.stuck = "w_o" in stuck
        w_f = enc_f.sample(th_f)
        w_o = enc_o.sample(th_o)
        if lost:
            lost = tuple(lost)  # an iterator is true when empty
        if lost:
            self.w_f = NAN if "w_f" in lost else w_f
            self.w_o = NAN if "w_o" in lost else w_o
            self._status(t, EncoderStatus.FAULT, "signal lost: " + ", ".join(lost))
            return
        self.w_f, self.w_o = w_f, w_o
        # (Encoder.valid of both, inline: every period)
        if not (len(enc_f._history) > enc_f.window and len(enc_o._history) > enc_o.window):
            self._status(t, EncoderStatus.INIT, "no speed history yet")
        elif self.status != _ENCODER_OK:
            self._status(t, _ENCODER_OK, "signals good")

    def _status(self, t: float, new: EncoderStatus, reason: str) -> None:
        if new != self.status:
            old, self.status = self.status, new
            self._emit(t, old.name, new.name, reason)

    def _emit(self, t: float, old: str, new: str, reason: str) -> None:
        tr = Transition(t, self.node, old, new, reason)
        self.transitions.append(tr)
        if self.listener is not None:
            self.listener(tr)

    def feedback(self) -> EncoderFb:
        r, w_f, w_o = self.w_range, self.w_f, self.w_o
        # _clip inline (every period)
        return EncoderFb(self.status, -r if w_f < -r else r if w_f > r else w_f, -r if w_o < -r else r if w_o > r else w_o)
