"""The `service:` section of a config: the fixed-rate controller service (`hil run`).

    service:
      rate_hz: 1000              # control cycle rate
      clock: wall                # wall (the service is the time master) | lockstep (one cycle per Sync frame)
      enable: auto               # auto: READY -> RUNNING by itself; command: only on a CAN/CLI run request
      realtime:
        priority: 0              # SCHED_FIFO priority 1..99; 0 = normal scheduling
        cpu: -1                  # CPU to pin the loop to; -1 = any
        lock_memory: false       # mlockall(MCL_CURRENT | MCL_FUTURE)
        timer_slack_ns: 1        # prctl(PR_SET_TIMERSLACK)
        spin_us: 0               # us before each deadline spent polling the clock instead of sleeping
                                 # (hides the wake-up latency; costs spin_us / period of a CPU)
      watchdog:                  # every time limit in seconds; docs/safety.md says how they nest inside the
                                 # drives' command timeouts (drivers.*.watchdog_timeout, the last line)
        stale_timeout: 0.08      # s without a good frame of a control-cycle feedback message (MotorFb,
                                 # EncoderFb) -> stale -> fault; slower frames (ClutchFb, SupervisorRef) go
                                 # stale after the longer of this and can.timeout_cycles of their own DBC
                                 # period; can.timeouts overrides either per message. With
                                 # safe_stop.torque_ramp and one period inside every drive's watchdog_timeout
        e2e_errors: 5            # E2E failures within e2e_window_s -> fault
        e2e_window_s: 0.1        # s
        overspeed: 1.05          # trip at this fraction of motor.speed_max (w_m) ...
        willis_tolerance: 5.0    # rad/s: |w_o - (a w_m + b w_f)| beyond this (+ 2 % of |w_o|) ...
        willis_cycles: 5         # ... in this many consecutive cycles -> fault (a count of readings, not a time)
        ready_timeout: 2.0       # s to hear from every driver before INIT gives up
        lockstep_timeout: 0.5    # s (wall) without a Sync frame in lockstep -> BUS fault (the time master
                                 # is gone): torque off at once, clutch safe, SAFE_STOP
        time_master_timeout: 10.0  # s (wall) lockstep: no Sync this long (none yet, or none since the last)
                                 # -> the run ends (the loss latched above; exit 3): at least ready_timeout
                                 # and lockstep_timeout (unset: 10 or the longer of those), at most 3600
        lost_time: 0.095         # s: a wall-clock wake-up later than this (the controller was silent that
                                 # long) -> INTERNAL fault: torque off at once, clutch safe, SAFE_STOP; a late
                                 # wake-up under it skips ahead and is counted (overruns). With one period
                                 # inside every drive's watchdog_timeout: beyond it the drive has stopped
        enable_timeout: 0.1      # s for the drivers to report ENABLED after RUNNING is entered
        reset_timeout: 0.1       # s a reset waits for the drivers to leave FAULT after its FAULT_RESET
        # deprecated, still read (one warning line): stale_cycles (control cycles; -> stale_timeout) and
        # e2e_window (control cycles; -> e2e_window_s)
      safe_stop:
        torque_ramp: 0.002       # s: torque command ramped to zero within this time
      log_every: 1.0             # s between timing-statistics log lines
      flush_every: 0.1           # s between telemetry flushes to disk (also on a fault and on exit)
      derivative_tau: 0.01       # s: first-order filter of the measured dw_f/dt behind P_fw
      sync: false                # wall clock: also send the Sync frame at the start of every cycle
      rate_warning:              # a loop that cannot keep its rate (wake-ups late by a period or more skip
                                 # ahead: the cycle is not run, the drive holds the last command) is
                                 # degraded control, not a fault: warned of, flagged, counted
        window: 1.0              # s of control periods over which the skipped fraction is measured (tumbling
                                 # windows; at least 10 periods): 1000 periods at 1 kHz resolve 0.1 %, one
                                 # scheduling stall (13.7 ms the worst measured beside CPU-bound work) stays
                                 # 1.4 %, and the flag follows the load within a second
        skipped_fraction: 0.05   # skipped periods / periods in a window above this -> degraded: the window's
                                 # CtrlDiag.rate_degraded, one warning line, the summary's count. Measured at
                                 # normal scheduling on a 2-core PC: alone and beside one CPU-bound process
                                 # 0.8-1 %, beside two 13-21 % (the tuning assumed every cycle): 5 % is five
                                 # times the first and a quarter of the second
        log_every: 60.0          # s (the service's time): at most one warning line per this interval (the
                                 # first at once; each says how many windows were degraded since the last)
      estimator:                 # what the strategies get from the frames (hil/service/estimator.py)
        kind: kalman             # kalman: a Kalman filter on hil.model fuses the three encoder speeds,
                                 #   predicts with the commands sent, bridges a missing frame;
                                 # measured: the frames' values, a missing frame bridged by the model;
                                 # held: the frames' values held (no model: a missing frame is only older)
        load_noise: 2.0          # N m/sqrt(s): how fast the unknown load torque may change (its random walk)
        model_noise: 0.5         # rad/s/sqrt(s): speed changes the model does not explain, per body
        clutch_drift: 0.01       # 1/sqrt(s): how fast the clutch law's factor may drift (adaptation; its
                                 #   random walk while the clutch is excited: a current and a slip)
        friction_drift: 0.01     # 1/sqrt(s): the same for the motor's and the flywheel's friction factors
      adaptation: on             # the slow parameters (docs/estimator.md): off: not estimated; monitor: the
                                 #   filter estimates the clutch law's and the friction's factors, reports them
                                 #   (telemetry, AdaptDiag, hil monitor, the drift warning), the strategies keep
                                 #   the config's; on (default: the measurements in docs/estimator.md): and the
                                 #   strategies run on them
      adaptation_band: 0.1       # a factor further than this from 1 (and its 95 % interval too): one warning
                                 #   line (run `hil identify` again), one more when it comes back
      adaptation_period: 0.05    # s between two refreshes of the strategies' model from the estimates (on)
      adaptation_deadband: 0.02  # on: a factor within this of 1 is not handed over (the config's is kept;
                                 #   handed over beyond it, given back under half of it): the undrifted drive's
                                 #   estimates stay within 2 % (docs/estimator.md), so there the control is
                                 #   adaptation off's, bit for bit; 0: every determined factor is handed over
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

from hil.schema import Section

log = logging.getLogger("hil.config")

CLOCKS = ("wall", "lockstep")
ESTIMATORS = ("kalman", "measured", "held")
ENABLE_MODES = ("auto", "command")
ADAPTATION = ("off", "monitor", "on")

@dataclass(frozen=True)
class RealtimeConfig:
    priority: int = 0
    cpu: int = -1
    lock_memory: bool = False
    timer_slack_ns: int = 1
    spin_us: int = 0


@dataclass(frozen=True)
class WatchdogConfig:
    stale_timeout: float = 0.08  # s
    e2e_errors: int = 5
    e2e_window_s: float = 0.1  # s
    overspeed: float = 1.05
    willis_tolerance: float = 5.0
    willis_cycles: int = 5
    ready_timeout: float = 2.0
    lockstep_timeout: float = 0.5
    time_master_timeout: float = 10.0  # s (wall): lockstep without a Sync this long ends the run
    lost_time: float = 0.095  # s: the drive's 100 ms less one period and 4 ms for transit
    enable_timeout: float = 0.1
    reset_timeout: float = 0.1
    # the key that set stale_timeout / e2e_window_s when a deprecated one did (for the problem lines)
    stale_key: str = field(default="stale_timeout", compare=False)
    e2e_window_key: str = field(default="e2e_window_s", compare=False)


@dataclass(frozen=True)
class EstimatorConfig:
    kind: str = "kalman"
    load_noise: float = 2.0
    model_noise: float = 0.5
    clutch_drift: float = 0.01  # 1/sqrt(s): 1 % (1 sd) in 1 s; the viscous law's own heat, 0.5 %/s at 600 W of slip
    friction_drift: float = 0.01  # 1/sqrt(s)


@dataclass(frozen=True)
class RateWarningConfig:
    window: float = 1.0  # s
    skipped_fraction: float = 0.05
    log_every: float = 60.0  # s


@dataclass(frozen=True)
class ServiceConfig:
    rate_hz: float = 1000.0
    clock: str = "wall"
    enable: str = "auto"
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    torque_ramp: float = 0.002
    log_every: float = 1.0
    flush_every: float = 0.1
    derivative_tau: float = 0.01
    sync: bool = False
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    rate_warning: RateWarningConfig = field(default_factory=RateWarningConfig)
    adaptation: str = "on"
    adaptation_band: float = 0.1
    adaptation_period: float = 0.05  # s
    adaptation_deadband: float = 0.02

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


def load_service(sec: Section) -> ServiceConfig:
    d = ServiceConfig()
    rt = sec.section("realtime", required=False)
    r = d.realtime
    realtime = RealtimeConfig(
        priority=rt.number("priority", r.priority, integer=True, nonneg=True, hi=99),
        cpu=rt.number("cpu", r.cpu, integer=True, lo=-1, hi=1023),  # Linux CPU_SETSIZE; hil run: this machine's
        lock_memory=rt.boolean("lock_memory", r.lock_memory),
        timer_slack_ns=rt.number("timer_slack_ns", r.timer_slack_ns, integer=True, positive=True),
        spin_us=rt.number("spin_us", r.spin_us, integer=True, nonneg=True, hi=10000),
    )
    rt.finish()
    wd = sec.section("watchdog", required=False)
    w = d.watchdog
    n_before = len(sec.problems.lines)
    rate_hz = sec.number("rate_hz", d.rate_hz, positive=True, hi=20000.0)
    rate_ok = len(sec.problems.lines) == n_before
    stale_timeout, stale_key = _seconds_or_cycles(wd, "stale_timeout", w.stale_timeout, "stale_cycles", rate_hz,
                                                  rate_ok, hi=60.0)
    e2e_window_s, e2e_key = _seconds_or_cycles(wd, "e2e_window_s", w.e2e_window_s, "e2e_window", rate_hz,
                                               rate_ok, hi=3600.0)
    watchdog = WatchdogConfig(
        stale_timeout=stale_timeout,
        e2e_errors=wd.number("e2e_errors", w.e2e_errors, integer=True, positive=True),
        e2e_window_s=e2e_window_s,
        overspeed=wd.number("overspeed", w.overspeed, lo=0.5, hi=2.0),
        willis_tolerance=wd.number("willis_tolerance", w.willis_tolerance, positive=True),
        willis_cycles=wd.number("willis_cycles", w.willis_cycles, integer=True, positive=True),
        ready_timeout=wd.number("ready_timeout", w.ready_timeout, positive=True),
        lockstep_timeout=wd.number("lockstep_timeout", w.lockstep_timeout, positive=True, hi=3600.0),
        time_master_timeout=wd.number("time_master_timeout", w.time_master_timeout, positive=True, hi=3600.0),
        lost_time=wd.number("lost_time", w.lost_time, positive=True, hi=60.0),
        enable_timeout=wd.number("enable_timeout", w.enable_timeout, positive=True, hi=60.0),
        reset_timeout=wd.number("reset_timeout", w.reset_timeout, positive=True, hi=60.0),
        stale_key=stale_key, e2e_window_key=e2e_key,
    )
    wait = max(watchdog.ready_timeout, watchdog.lockstep_timeout)
    if not wd.has("time_master_timeout") and watchdog.time_master_timeout < wait:
        # unset: no shorter than the two it follows (a config valid before the key stays valid)
        watchdog = replace(watchdog, time_master_timeout=wait)
    elif watchdog.time_master_timeout < wait:
        # the loss is latched (the safe state commanded) before the run ends on it
        wd.problems.add(wd.key("time_master_timeout"), watchdog.time_master_timeout,
                        f"must be at least ready_timeout and lockstep_timeout ({wait:g} s): the time master's "
                        f"loss is latched, the safe state commanded, before the run ends")
    wd.finish()
    ss = sec.section("safe_stop", required=False)
    torque_ramp = ss.number("torque_ramp", d.torque_ramp, nonneg=True, hi=10.0)
    ss.finish()
    es = sec.section("estimator", required=False)
    e = d.estimator
    estimator = EstimatorConfig(
        kind=es.choice("kind", ESTIMATORS, e.kind),
        load_noise=es.number("load_noise", e.load_noise, positive=True, hi=1e6),
        model_noise=es.number("model_noise", e.model_noise, positive=True, hi=1e6),
        clutch_drift=es.number("clutch_drift", e.clutch_drift, positive=True, hi=10.0),
        friction_drift=es.number("friction_drift", e.friction_drift, positive=True, hi=10.0),
    )
    es.finish()
    rw = sec.section("rate_warning", required=False)
    r = d.rate_warning
    rate_warning = RateWarningConfig(
        window=rw.number("window", r.window, positive=True, hi=3600.0),
        skipped_fraction=rw.number("skipped_fraction", r.skipped_fraction, positive=True, hi=1.0),
        log_every=rw.number("log_every", r.log_every, positive=True, hi=86400.0),
    )
    if rate_ok and rate_warning.window * rate_hz < 10 - 1e-9:
        rw.problems.add(rw.key("window"), rate_warning.window,
                        f"must be at least 10 control periods ({1e4 / rate_hz:g} ms at rate_hz {rate_hz:g}): a "
                        "fraction of fewer periods is no measure of the rate")
    rw.finish()
    cfg = ServiceConfig(
        rate_hz=rate_hz,
        clock=sec.choice("clock", CLOCKS, d.clock),
        enable=sec.choice("enable", ENABLE_MODES, d.enable),
        realtime=realtime,
        watchdog=watchdog,
        torque_ramp=torque_ramp,
        log_every=sec.number("log_every", d.log_every, positive=True),
        flush_every=sec.number("flush_every", d.flush_every, positive=True, hi=60.0),
        derivative_tau=sec.number("derivative_tau", d.derivative_tau, nonneg=True, hi=10.0),
        sync=sec.boolean("sync", d.sync),
        estimator=estimator,
        rate_warning=rate_warning,
        adaptation=_adaptation(sec, d.adaptation),
        adaptation_band=sec.number("adaptation_band", d.adaptation_band, positive=True, hi=10.0),
        adaptation_period=sec.number("adaptation_period", d.adaptation_period, positive=True, hi=60.0),
        adaptation_deadband=sec.number("adaptation_deadband", d.adaptation_deadband, nonneg=True, hi=1.0),
    )
    if cfg.adaptation != "off" and estimator.kind == "held":
        if sec.has("adaptation"):
            sec.problems.add(sec.key("adaptation"), cfg.adaptation, "needs a model-based estimator: "
                             "service.estimator.kind kalman or measured (held has no model)")
        cfg = replace(cfg, adaptation="off")  # the default: nothing to estimate with
    if rate_ok and realtime.spin_us * 1e-6 >= 0.5 / rate_hz:
        rt.problems.add(rt.key("spin_us"), realtime.spin_us,
                        f"must be under half the control period ({0.5e6 / rate_hz:g} us at rate_hz {rate_hz:g})")
    for key, value in ((watchdog.stale_key, watchdog.stale_timeout), (watchdog.e2e_window_key, watchdog.e2e_window_s)):
        if rate_ok and key in ("stale_timeout", "e2e_window_s") and value < 1.0 / rate_hz - 1e-12:
            wd.problems.add(wd.key(key), value, f"must be at least one control period ({1e3 / rate_hz:g} ms at "
                                                f"rate_hz {rate_hz:g})")
    if rate_ok and cfg.watchdog.lost_time < 2.0 / cfg.rate_hz:
        wd.problems.add(wd.key("lost_time"), cfg.watchdog.lost_time,
                         f"must be at least two control periods ({2e3 / cfg.rate_hz:g} ms at rate_hz {cfg.rate_hz:g})")
    sec.finish()
    return cfg


def _adaptation(sec: Section, default: str) -> str:
    """service.adaptation: off | monitor | on; YAML reads a bare off / on as a boolean: taken as meant."""
    value = sec.data.get("adaptation", default)
    if isinstance(value, bool):
        sec.used.add("adaptation")
        return "on" if value else "off"
    return sec.choice("adaptation", ADAPTATION, default)


def _seconds_or_cycles(wd: Section, key: str, default: float, old_key: str, rate_hz: float, rate_ok: bool,
                       hi: float) -> tuple[float, str]:
    """A watchdog time in seconds (``key``), or from its deprecated form in control cycles (``old_key``,
    mapped at rate_hz, one warning line); both given is a problem. Returns (seconds, the key used)."""
    if not wd.has(old_key):
        return wd.number(key, default, positive=True, hi=hi), key
    n = len(wd.problems.lines)
    cycles = wd.number(old_key, 1, integer=True, positive=True, hi=1_000_000)
    if len(wd.problems.lines) > n:
        return default, old_key
    if wd.has(key):
        wd.check(False, old_key, cycles, f"is deprecated and {wd.key(key)} is given too: keep {wd.key(key)} only")
        return wd.number(key, default, positive=True, hi=hi), key
    seconds = cycles / rate_hz if rate_ok else default
    log.warning("%s: %s (control cycles) is deprecated: read as %s = %g s (%d cycles at rate_hz %g); write %s",
                wd.problems.source or "config", wd.key(old_key), key, seconds, cycles, rate_hz, wd.key(key))
    return seconds, old_key
