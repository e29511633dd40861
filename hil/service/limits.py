"""The service's time limits: every watchdog's seconds from the config, as whole control cycles, and the
rule that they nest inside the drives' own command timeouts (docs/safety.md).

The drive's command timeout (``drivers.motor.watchdog_timeout``, ``drivers.clutch.watchdog_timeout``) is
the last line: a drive that hears no valid DriveCmd for that long latches CMD_TIMEOUT and zeroes its
torque by itself, whatever became of the controller. The controller's own limits sit inside it, so that
while the controller runs it is always the first to act on a loss (with its ramp and its safe clutch):

* feedback staleness: a feedback message without a good frame for its limit trips STALE_FEEDBACK; the
  torque is then zero within ``safe_stop.torque_ramp``: limit + torque_ramp + one period <= the drive's
  timeout;
* lost time: a wall-clock wake-up later than ``lost_time`` (the controller was silent that long) trips
  INTERNAL; under it the wake-up skips ahead and is counted. lost_time + one period <= the drive's
  timeout: a stall the drive may have stopped on is always the controller's fault too.

``nesting_problems`` is that rule, one line per limit outside (naming both keys); ``hil run``, the
service and ``hil check-config`` refuse such a config. ``Limits`` holds the numbers the fault policy
(``hil.service.safety``) and the monitor (``hil.service.monitor``) judge with. No I/O, no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.config import Config
from hil.schema import Problems

FEEDBACK = ("MotorFb", "EncoderFb", "ClutchFb")  # the drive's measurements (the strategies' Feedback)
DRIVE_TIMEOUTS = ("motor", "clutch")  # drivers.<node>.watchdog_timeout
EPS = 1e-9


def cycles(seconds: float, period: float) -> int:
    """Whole control cycles covering ``seconds`` (rounded up, at least one)."""
    return max(1, int(math.ceil(seconds / period - EPS)))


@dataclass(frozen=True)
class Stale:
    """The staleness limit of one watched message: ``seconds`` (``cycles`` control cycles) without a good
    frame; ``key``: the config key that sets it."""

    name: str
    seconds: float
    cycles: int
    key: str


def stale_limits(cfg: Config, codec, period: float) -> tuple[Stale, ...]:
    """The limit of each feedback message and of SupervisorRef (last): ``can.timeouts`` when it names the
    message; a control-cycle message (MotorFb, EncoderFb) ``service.watchdog.stale_timeout``; a slower one
    (ClutchFb, SupervisorRef) the longer of that and ``can.timeout_cycles`` of its own DBC period (never judged
    faster than it is sent)."""
    wd = cfg.service.watchdog
    overrides = dict(cfg.can.timeouts)
    stale_key = "service.watchdog." + wd.stale_key
    out = []
    for name in FEEDBACK + ("SupervisorRef",):
        spec = codec.spec(name)
        if name in overrides:
            seconds, key = overrides[name], f"can.timeouts.{name}"
        elif spec.control_cycle:
            seconds, key = wd.stale_timeout, stale_key
        else:
            own = cfg.can.timeout(spec, period)
            seconds, key = (own, "can.timeout_cycles") if own > wd.stale_timeout else (wd.stale_timeout, stale_key)
        out.append(Stale(name, seconds, cycles(seconds, period), key))
    return tuple(out)


@dataclass(frozen=True)
class Limits:
    """The policy's numbers from the config: seconds as whole control cycles, speeds in rad/s."""

    lost_time: float  # s: a wall-clock wake-up later than this is lost time
    ready_timeout: float  # s (for the messages)
    enable_timeout: float
    reset_timeout: float
    lockstep_timeout: float
    overspeed: float  # the trip's multiple of motor.speed_max
    ready_cycles: int  # INIT gives up after this many cycles
    enable_cycles: int  # the drivers must report ENABLED within this many cycles of RUNNING
    reset_cycles: int  # a reset's FAULT_RESET is verified within this many cycles
    ramp_cycles: int  # the torque ramps to zero over this many cycles (0: at once)
    w_trip: float  # rad/s: |w_m| above this trips OVERSPEED
    w_clear: float  # rad/s: a reset needs |w_m| at most this (motor.speed_max)
    stale: tuple[Stale, ...] = ()  # per feedback message and SupervisorRef (with a codec)
    e2e_window_cycles: int = 100  # the E2E window (watchdog.e2e_window_s) in cycles
    drive_timeout: float = math.inf  # s: the smaller of the drives' command timeouts (the last line)
    time_master_timeout: float = math.inf  # s (wall): lockstep without a Sync this long ends the run

    @staticmethod
    def from_config(cfg: Config, period: float, codec=None) -> "Limits":
        """``codec`` (the DBC's, for the slower messages' periods): with it, the staleness limits too."""
        wd, sc = cfg.service.watchdog, cfg.service
        return Limits(
            lost_time=wd.lost_time, ready_timeout=wd.ready_timeout, enable_timeout=wd.enable_timeout,
            reset_timeout=wd.reset_timeout, lockstep_timeout=wd.lockstep_timeout, overspeed=wd.overspeed,
            ready_cycles=cycles(wd.ready_timeout, period), enable_cycles=cycles(wd.enable_timeout, period),
            reset_cycles=cycles(wd.reset_timeout, period),
            ramp_cycles=int(math.ceil(sc.torque_ramp / period - EPS)) if sc.torque_ramp > 0 else 0,
            w_trip=wd.overspeed * cfg.motor.speed_max, w_clear=cfg.motor.speed_max,
            stale=stale_limits(cfg, codec, period) if codec is not None else (),
            e2e_window_cycles=cycles(wd.e2e_window_s, period),
            drive_timeout=min(getattr(cfg.drivers, n).watchdog_timeout for n in DRIVE_TIMEOUTS),
            time_master_timeout=wd.time_master_timeout)

    def stale_of(self, name: str) -> Stale:
        return next(s for s in self.stale if s.name == name)


def nesting_problems(cfg: Config, codec) -> list[str]:
    """One line per controller limit not inside the drives' command timeouts (docs/safety.md), naming
    both keys; empty when they nest. The feedback messages' staleness (+ torque_ramp + one period) and
    lost_time (+ one period) against the smaller of drivers.motor / drivers.clutch watchdog_timeout."""
    sc = cfg.service
    period = sc.period
    node = min(DRIVE_TIMEOUTS, key=lambda n: getattr(cfg.drivers, n).watchdog_timeout)
    drive = getattr(cfg.drivers, node).watchdog_timeout
    drive_key = f"drivers.{node}.watchdog_timeout = {drive:g} s"
    why = "the drive's command timeout is the last line, the controller's limits sit inside it (docs/safety.md)"
    problems = Problems(cfg.source)
    seen = set()
    for s in stale_limits(cfg, codec, period):
        if s.name not in FEEDBACK or s.key in seen:  # the supervisor is not feedback (its own rules)
            continue
        seen.add(s.key)
        if s.seconds + sc.torque_ramp + period > drive + EPS:
            value = (cfg.can.timeout_cycles if s.key == "can.timeout_cycles" else
                     round(s.seconds / period) if s.key.endswith("_cycles") else s.seconds)
            what = f"({s.name} stale after {s.seconds:g} s) " if s.key == "can.timeout_cycles" else ""
            problems.add(s.key, value, f"{what}with service.safe_stop.torque_ramp ({sc.torque_ramp:g} s) and one "
                                       f"period ({period * 1e3:g} ms) must be inside {drive_key}: {why}")
    if sc.watchdog.lost_time + period > drive + EPS:
        problems.add("service.watchdog.lost_time", sc.watchdog.lost_time,
                     f"with one period ({period * 1e3:g} ms) must be inside {drive_key}: {why}")
    return problems.lines
