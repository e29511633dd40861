"""The service's safety: the fault policy (which check trips which fault in which state), the reset's
verdict, what the drivers are asked for, and the output (the torque limit, the ramp to zero, the safe
clutch), as functions that return decisions. No I/O and no state of their own: the service applies the
decisions (``StateMachine.trip``, the outputs it sends), so each rule is testable without a bus.

Faults and the cause that must be gone before a reset is accepted:

    STALE_FEEDBACK  a watched message missing for its limit;     every watched message fresh (the
                    RUNNING with `--supervisor`: the supervisor   supervisor is not needed: a stopped
                    silent for its SupervisorRef timeout          drive does not wait for it)
    E2E             >= e2e_errors bad frames in e2e_window_s,    no bad frame within the window
                    or can.e2e_fault_threshold in a row
    DRIVER_FAULT    a driver in FAULT, the encoder node not OK,  the drivers leave FAULT after the
                    a speed/current not available, a driver       reset's FAULT_RESET (verified within
                    leaving ENABLED while running, or not         reset_timeout), speeds available
                    enabling within enable_timeout
    OVERSPEED       |w_m| > overspeed * motor.speed_max          |w_m| <= motor.speed_max
    WILLIS          |w_o - (a w_m + b w_f)| > tol + 2 % |w_o|    the residual back within tolerance
                    for willis_cycles cycles
    BUS             lockstep: no Sync for lockstep_timeout;       Syncs arrive again / a send works
                    sends failing 3 cycles in a row
    INTERNAL        wall clock: a wake-up later than lost_time;   (a past event: gone)
                    a strategy exception or a non-finite command
    CLUTCH_HEAT     the clutch's estimated temperature above      the estimate back at clutch_heat.limit
                    clutch_heat.limit despite the derating         - derate_margin (hil.service.heat)

The checks themselves are the monitor's (``hil.service.monitor.Health``); the order here is the policy:
lost time and a failing bus first (in any state but a latched one), then in INIT the E2E window and
readiness (``ready_timeout``), in READY / RUNNING the E2E window (bad frames also make a message
stale), staleness, the drivers, overspeed, Willis. The time limits and how they nest inside the drives'
command timeouts: ``hil.service.limits`` (``Limits``, built once from the config; docs/safety.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.model import Params, equations as eq
from hil.protocol.messages import ClutchFault, ClutchMode, DriverRequest, DriverState, EncoderStatus, MotorFault, \
    MotorMode
from hil.service.limits import Limits, nesting_problems  # noqa: F401 - the policy's numbers, here
from hil.service.monitor import Health
from hil.service.state import Fault, State

SEND_FAILURES_TO_TRIP = 3
LATCHED = (State.FAULT, State.SAFE_STOP)
# the members the per-cycle rules compare with, looked up once
RUNNING, READY = State.RUNNING, State.READY
ENABLED, DISABLED = DriverState.ENABLED, DriverState.DISABLED
BOTH_ENABLE = (DriverRequest.ENABLE, DriverRequest.ENABLE)


@dataclass(frozen=True)
class Trip:
    """A decision to latch ``fault``; ``immediate``: torque off at once, no ramp (lost time)."""

    fault: Fault
    reason: str
    immediate: bool = False


@dataclass
class Enabling:
    """RUNNING entered, the drivers not yet ENABLED: the deadlines (cycles) they must meet."""

    active: bool = False
    motor_deadline: int = 0
    clutch_deadline: int = 0


# --- the fault policy ---------------------------------------------------------------------------------

def time_and_bus(late: float | None, overruns: int, failing: bool, failing_cycles: int, lim: Limits) -> Trip | None:
    """Lost time (wall clock: ``late`` s behind the cycle's deadline, after its read; None in lockstep) and a
    failing bus; asked in every state but a latched one, before anything else."""
    if late is not None and late > lim.lost_time:
        return Trip(Fault.INTERNAL, f"lost time: {late * 1e3:.1f} ms behind the deadline (lost_time "
                                    f"{lim.lost_time * 1e3:g} ms), {overruns} overruns", immediate=True)
    if failing and failing_cycles >= SEND_FAILURES_TO_TRIP:
        return Trip(Fault.BUS, f"CAN send failing for {failing_cycles} cycles")
    return None


def init_check(h: Health, waited: int, lim: Limits) -> Trip | bool:
    """INIT: a Trip, True (every driver heard from and READY: go READY) or False (keep waiting);
    ``waited``: cycles since INIT was entered."""
    if h.e2e:
        return Trip(Fault.E2E, h.e2e)
    why = h.not_ready
    if not why:
        return True
    if waited >= lim.ready_cycles:
        fault = Fault.DRIVER_FAULT if "FAULT" in why or "not available" in why else Fault.STALE_FEEDBACK
        return Trip(fault, f"not ready within ready_timeout {lim.ready_timeout:g} s: {why}")
    return False


def drive_check(st: State, h: Health, cycle: int, en: Enabling, lim: Limits, heat: str = "") -> Trip | None:
    """READY / RUNNING: every check, E2E first (bad frames also make a message stale); ``heat``: why the
    clutch's heat limit is not kept (hil.service.heat; "" when it is), checked last."""
    if h.e2e:
        return Trip(Fault.E2E, h.e2e)
    if h.stale:
        return Trip(Fault.STALE_FEEDBACK, h.stale)
    if h.supervisor and st == RUNNING:  # READY: a quiet supervisor stops nothing (nothing runs)
        return Trip(Fault.STALE_FEEDBACK, f"supervisor silent while running: {h.supervisor}")
    drv = h.driver or driver_state_cause(st, h, cycle, en, lim)
    if drv:
        return Trip(Fault.DRIVER_FAULT, drv)
    w_m = h.w_m
    if abs(w_m) > lim.w_trip:
        return Trip(Fault.OVERSPEED, f"|w_m| = {abs(w_m):.2f} rad/s > {lim.w_trip:.2f} rad/s "
                                     f"({lim.overspeed:g} x motor.speed_max)")
    if h.willis:
        return Trip(Fault.WILLIS, h.willis)
    if heat:
        return Trip(Fault.CLUTCH_HEAT, heat)
    return None


def driver_state_cause(st: State, h: Health, cycle: int, en: Enabling, lim: Limits) -> str:
    """What the drivers must report in READY / RUNNING (their state, not only their fault bits)."""
    ms, cs = h.motor_state, h.clutch_state
    if st == READY:
        if ms == DISABLED:
            return "MotorDriver dropped to DISABLED"
        if cs == DISABLED:
            return "ClutchDriver dropped to DISABLED"
        return ""
    # RUNNING
    if en.active:
        if ms == ENABLED:
            return ""
        if cycle >= en.motor_deadline:
            return f"MotorDriver not ENABLED within enable_timeout {lim.enable_timeout:g} s ({ms.name})"
        return ""
    if ms != ENABLED:
        return f"MotorDriver left ENABLED ({ms.name}) while running"
    if cs != ENABLED:
        if cs == DISABLED or cycle >= en.clutch_deadline:
            return f"ClutchDriver not ENABLED while running ({cs.name})"
    return ""


def lockstep_silence(sync_cycle: int | None, silent: float, lim: Limits, answered: bool = True) -> Trip | None:
    """Lockstep, no Sync for ``silent`` wall seconds: lost time after lockstep_timeout (the time master is
    gone: BUS), or no first Sync within ready_timeout (STALE_FEEDBACK); both immediate.

    ``answered`` False: the time master has not stepped on the service's commands yet (fewer than two
    cycles run). A simulator that ran without a controller steps only every
    drivers.lockstep.command_timeout (1 s) and the service may join just after one of its Syncs: until
    the master has answered, its silence is judged against ready_timeout, not lockstep_timeout."""
    if sync_cycle is None:
        if silent < lim.ready_timeout:
            return None
        return Trip(Fault.STALE_FEEDBACK, f"no Sync from the time master within ready_timeout "
                                          f"{lim.ready_timeout:g} s", immediate=True)
    if not answered:
        if silent < max(lim.ready_timeout, lim.lockstep_timeout):
            return None
        return Trip(Fault.BUS, f"lost time: no Sync for {silent:.3f} s after cycle {sync_cycle}: the time master "
                               f"did not step on the service's first commands (ready_timeout "
                               f"{lim.ready_timeout:g} s)", immediate=True)
    if silent < lim.lockstep_timeout:
        return None
    return Trip(Fault.BUS, f"lost time: no Sync for {silent:.3f} s (lockstep_timeout {lim.lockstep_timeout:g} s) "
                           f"after cycle {sync_cycle}", immediate=True)


def time_master_gone(sync_cycle: int | None, silent: float, lim: Limits) -> str:
    """Lockstep, no Sync for ``silent`` wall seconds: past time_master_timeout the run ends (the loss was
    latched at ready_timeout / lockstep_timeout, the safe state commanded); the reason, or ""."""
    if silent < lim.time_master_timeout:
        return ""
    since = "since the start" if sync_cycle is None else f"since cycle {sync_cycle}"
    return (f"time master lost: no Sync for {silent:.1f} s {since} (service.watchdog.time_master_timeout "
            f"{lim.time_master_timeout:g} s)" + (": is firmware-sim --clock lockstep serving this channel?"
                                                   if sync_cycle is None else ""))


# --- resets -------------------------------------------------------------------------------------------

def present_causes(h: Health, lim: Limits, *, no_sync: bool, failing: bool, heat: str = "") -> str:
    """The causes of a latched fault (or of any other fault condition) still present: "" lets a reset
    through. The drivers' own latched faults are not here: the reset's FAULT_RESET handles them. ``heat``:
    the clutch still above its heat target (hil.service.heat)."""
    out = [heat] if heat else []
    if h.stale:
        out.append(h.stale)
    if h.e2e:
        out.append("E2E " + h.e2e)
    if h.w_m == h.w_m and abs(h.w_m) > lim.w_clear:
        out.append(f"|w_m| = {abs(h.w_m):.2f} rad/s above motor.speed_max {lim.w_clear:g}")
    if h.willis_off:
        out.append("Willis residual beyond tolerance")
    if h.encoder_status == EncoderStatus.FAULT:
        out.append("Encoder FAULT")
    if no_sync:
        out.append("no Sync")
    if failing:
        out.append("CAN send failing")
    return "; ".join(out)


def reset_verification(h: Health, cycle: int, requested: int, deadline: int, lim: Limits) -> str | None:
    """A reset waiting for the drivers to leave FAULT after its FAULT_RESET (sent at cycle ``requested``):
    None while waiting, "" once they did (every frame used came after the request), else why it failed
    (``deadline`` passed)."""
    if not h.in_fault and h.fresh_since(requested):
        return ""
    if cycle >= deadline:
        still = h.driver or ", ".join(h.in_fault)
        return f"{still} after FAULT_RESET (reset_timeout {lim.reset_timeout:g} s)"
    return None


def start_resets(motor: tuple[DriverState, MotorFault] | None,
                 clutch: tuple[DriverState, ClutchFault] | None) -> tuple[str, ...]:
    """At the service's start (its first INIT): the drivers latched in CMD_TIMEOUT, the one fault a
    controller's own absence causes (it crashed, its PC rebooted: the drives stayed up and timed out).
    Their cause ends with this start, so each is sent one FAULT_RESET (verified within reset_timeout);
    a driver latched in any other fault keeps it until an operator's reset. ``motor``/``clutch``: the
    latest frames' (state, fault), None before the first."""
    out = []
    if motor is not None and motor[0] == DriverState.FAULT and motor[1] == MotorFault.CMD_TIMEOUT:
        out.append("MotorDriver")
    if clutch is not None and clutch[0] == DriverState.FAULT and clutch[1] == ClutchFault.CMD_TIMEOUT:
        out.append("ClutchDriver")
    return tuple(out)


# --- what the drivers are asked for, and the output ---------------------------------------------------

def driver_requests(st: State, h: Health, tau_out: float, safe_hold: bool, resetting: bool,
                    start_reset: tuple[str, ...] = ()) -> tuple[int, int]:
    """StateRequest's (motor, clutch) requests: ENABLE both while RUNNING; else READY, but ENABLE the motor
    while its torque still ramps down and the clutch while it holds its safe state; FAULT_RESET to a
    driver in FAULT while a reset is verified, and to the drivers of ``start_reset`` (``start_resets``)."""
    if st == RUNNING:
        req = BOTH_ENABLE
    else:
        motor_on = tau_out != 0.0 and h.motor_state == DriverState.ENABLED
        clutch_on = safe_hold and h.clutch_state == DriverState.ENABLED and st != State.INIT
        req = (DriverRequest.ENABLE if motor_on else DriverRequest.READY,
               DriverRequest.ENABLE if clutch_on else DriverRequest.READY)
    if resetting or start_reset:
        faulted = h.in_fault if resetting else tuple(d for d in start_reset if d in h.in_fault)
        req = (DriverRequest.FAULT_RESET if "MotorDriver" in faulted else req[0],
               DriverRequest.FAULT_RESET if "ClutchDriver" in faulted else req[1])
    return req


def limited_torque(p: Params, tau_demand: float, i_clutch: float, w_m: float) -> float:
    """The demand within the motor's limit at the measured speed (hil.model.equations.torque_limit);
    ValueError for a non-finite command or speed (the policy latches INTERNAL): at a nan speed the limit is
    nan, and every comparison with it false would pass the demand unlimited."""
    lim = eq.torque_limit(p, eq.FLOAT, w_m)
    if not lim == lim:
        raise ValueError(f"the motor's torque limit is unknown at w_m = {w_m!r}: no torque without a speed")
    tau = lim if tau_demand > lim else (-lim if tau_demand < -lim else tau_demand)
    if not (tau == tau and i_clutch == i_clutch):
        raise ValueError(f"non-finite command tau_m = {tau_demand!r}, i_clutch = {i_clutch!r}")
    return tau


def ramp_step(tau_out: float, ramp_cycles: int, immediate: bool) -> tuple[float, float]:
    """At a stop: (the torque now, the step it then ramps down by each cycle): zero at once when
    ``immediate`` (lost time) or no ramp is configured, else |tau| / ramp_cycles."""
    if immediate or ramp_cycles == 0:
        return 0.0, 0.0
    return tau_out, abs(tau_out) / ramp_cycles


def ramped(tau: float, step: float) -> float:
    """One cycle of the ramp to zero (N m)."""
    if tau == 0.0:
        return tau
    mag = abs(tau) - step
    return 0.0 if mag <= 1e-12 or step == 0.0 else math.copysign(mag, tau)


def safe_outputs(tau: float, safe_hold: bool, i_hold: float) -> tuple[MotorMode, ClutchMode, float]:
    """Not driving: the motor mode follows the (ramping) torque; the clutch in its configured safe state
    (hold: the current it had when driving stopped; release: none). (motor mode, clutch mode, current)."""
    motor = MotorMode.TORQUE if tau != 0.0 else MotorMode.OFF
    if safe_hold:
        return motor, ClutchMode.HOLD, i_hold
    return motor, ClutchMode.RELEASE, 0.0
