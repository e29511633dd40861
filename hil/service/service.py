"""The controller service, the manager of ros2_control's shape: it owns one cycle and only orchestrates
the rooms that each have one reason to change.

    link        hil.service.link        CAN read / write, frame timing, send failures, the final frames
    monitor     hil.service.monitor     the latest frames -> one Health snapshot + the Feedback per cycle
    safety      hil.service.safety      the fault policy and the output ramp, as decisions
    controller  hil.service.controller  the strategy (or open loop, or excitation) -> the command
    telemetry   hil.service.telemetry   one row per cycle, by column name
    loops       hil.service.loops       wall clock and lockstep around ``cycle``; the StopFlag
    reset       hil.service.reset       the reset procedure: a latched fault's reset, the start's FAULT_RESET

One cycle (``cycle``), one way through: ``link.read`` (drain the RX queue, E2E-check, decode, the Sync of
lockstep) -> ``monitor.observe`` (Health, Feedback) -> the fault policy on Health (a fault latches:
StateMachine.trip) and the requests (reset, run, stop) -> in RUNNING with the drivers enabled
``controller.update`` on the Feedback, its torque limited (safety); otherwise the ramp to zero and the
safe clutch -> ``link.write`` (StateRequest, CtrlHeartbeat, DriveCmd last) -> after the command is out, the
telemetry row, the sd_notify watchdog, the periodic timing line.

Lockstep in one process (the bench: the virtual hardware is the time master on a virtual bus)::

    svc = Service(cfg, bus, ScenarioReference(scn), clock="lockstep", telemetry=MemoryTelemetry())
    svc.start()
    hw.start()                          # feedback + Sync(0)
    for _ in range(n):
        svc.cycle()                     # read (feedback, Sync), monitor, policy, command, DriveCmd
        hw.poll(); hw.advance()         # the drivers take the commands, the plant steps, next Sync
    svc.close()                         # final safe frames, telemetry flushed, timing report

Across processes ``svc.run(stop)`` blocks (``hil.service.loops``): wall clock (absolute deadlines,
skip-ahead, real-time set-up, gc paused) or lockstep (one cycle per Sync, ``lockstep_timeout`` wall seconds
without one is lost time).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Any, Callable, Sequence

import can

from hil.config import Config
from hil.control.types import Command
from hil.errors import ConfigError, HilError
from hil.model import Params
from hil.protocol.codec import get_codec
from hil.protocol.fit import reference_problems
from hil.protocol.messages import ClutchMode, DriverState, MotorMode, SupervisorRef, SupervisorRequest
from hil.protocol.profile import ProfileIO, error_columns, make_profile
from hil.service import loops, safety
from hil.clock import Tick, exact_time_divisor
from hil.service.controller import Controller
from hil.service.link import Link
from hil.service.loops import RunSummary, StopFlag
from hil.service.adaptation import Adaptation
from hil.service.estimator import make_estimator
from hil.service.monitor import FeedbackMonitor
from hil.service.notify import Notifier
from hil.service.reference import ReferenceSource, SupervisorReference
from hil.service.reset import ResetProcedure, drive_setup
from hil.service.speeds import make_encoder_drive, open_drives, speed_routes
from hil.service.state import Fault, State, StateMachine
from hil.service.telemetry import CycleRecorder, MeasuredTerms, NullTelemetry, TelemetrySink, command_columns
from hil.service.timing import CycleTimes, RateWatch

log = logging.getLogger("hil.service")

NAN = math.nan
# the members the cycle compares with, looked up once
RUNNING, FAULT, READY, INIT = State.RUNNING, State.FAULT, State.READY, State.INIT
ENABLED = DriverState.ENABLED
SUP_NONE = SupervisorRequest.NONE
TORQUE, CURRENT = MotorMode.TORQUE, ClutchMode.CURRENT


class Service:
    """The controller service around one python-can bus (owned by the caller)."""

    def __init__(self, cfg: Config, bus: can.BusABC, reference: ReferenceSource, *,
                 strategy: str | None = None, clock: str | None = None, enable: str | None = None,
                 telemetry: TelemetrySink | None = None, can_log: Any = None, notifier: Notifier | None = None,
                 extra_columns: Sequence[str] = (), extra: Callable[[], Sequence[float]] | None = None,
                 perf: Callable[[], float] = time.perf_counter, realtime: Any = None):
        sc = cfg.service
        self.cfg, self.reference, self.perf = cfg, reference, perf
        self.mode = clock or sc.clock
        if self.mode not in ("wall", "lockstep"):
            raise HilError(f"clock {self.mode!r}: must be wall or lockstep")
        self._wall = self.mode == "wall"
        self.enable_mode = enable or sc.enable
        if self.enable_mode not in ("auto", "command"):
            raise HilError(f"enable {self.enable_mode!r}: must be auto or command")
        self.realtime = realtime if realtime is not None else sc.realtime
        self.period = period = sc.period
        self.sync_out = sc.sync  # wall clock: send the Sync frame that starts each cycle
        codec = get_codec(cfg.can.dbc or None)
        problems = reference_problems(cfg.can, cfg.source) + safety.nesting_problems(cfg, codec)
        if problems:
            raise ConfigError(problems)

        # the rooms: the model's parameters once, passed down to each
        self.p = Params.from_config(cfg)
        self.ctrl = Controller(cfg, self.p, period, reference, strategy=strategy,
                               clock=perf if self.mode == "wall" else None)
        self.open_loop, self._heat = self.ctrl.open_loop, self.ctrl.heat  # the heat (None: off): observed per cycle
        # SupervisorRef is obeyed only with the supervisor as the reference source (`hil run --supervisor`)
        self.supervisor_source = isinstance(reference, SupervisorReference)
        self.supervisor_mode = reference.mode if self.supervisor_source else None  # "watch" | "hold" | None
        # the motor drive's profile (hil.protocol.profile; None: drive.dbc's native drive), its start in start()
        self.profile, self.encoder_drive = make_profile(cfg, period), make_encoder_drive(cfg, period)  # + speeds.py
        self.peer: Callable[[], Any] | None = None  # one process (the bench): the other end's poll, for the start
        self.link = link = Link(bus, codec, cfg.can, period, lockstep=self.mode == "lockstep", can_log=can_log,
                                supervisor=self.supervisor_source, supervisor_mode=self.supervisor_mode,
                                profile=self.profile, encoder_drive=self.encoder_drive)
        self.rx = link.rx
        # the fault policy's numbers, every time limit in cycles (hil.service.limits; docs/safety.md)
        self.lim = safety.Limits.from_config(cfg, period, codec)
        if self.ctrl.excitation is not None and sc.adaptation == "on":
            # an identification run measures the drive: its loop runs on the config's model, unadapted, so two
            # runs of one rig excite it alike (docs/identification.md); `monitor`, asked for, is kept (the online
            # estimates beside the fit, the filter carrying them)
            cfg = dataclasses.replace(cfg, service=dataclasses.replace(sc, adaptation="off"))
        self.mon = mon = FeedbackMonitor(cfg, self.p, sc.watchdog, codec, self.rx, period, self.supervisor_mode,
                                         limits=self.lim, estimator=make_estimator(cfg, self.p, period))
        link.route = {**mon.route(), SupervisorRef: self._on_supervisor, **speed_routes(self.encoder_drive, mon)}
        link.on_bad = mon.bad_frame
        self.h, self.fb = mon.health(-1), mon.feedback(-1)  # the cycle's (observe())
        self.adaptation = Adaptation(cfg, mon.estimator, self.ctrl, link.diagnostics, period)  # service.adaptation
        self.ramp_cycles = self.lim.ramp_cycles
        self.safe_hold = cfg.clutch.safe_state == "hold"
        self.telemetry = telemetry if telemetry is not None else NullTelemetry()
        terms = MeasuredTerms(self.p, self.ctrl.cmap.kind, cfg.control.slip_floor, period, sc.derivative_tau)
        extra_columns, extra = error_columns(self.profile, self.encoder_drive, extra_columns, extra)  # the drives' codes
        self.recorder = CycleRecorder(self.telemetry, terms, extra_columns, extra)
        self.columns = self.recorder.columns
        self.can_log = can_log
        self.notifier = notifier if notifier is not None else Notifier({})
        self.log_every = max(1, int(round(sc.log_every / period)))
        # the state machine; every transition is one log line (state.py), flushes telemetry, tells systemd
        self.sm = StateMachine(on_transition=self._on_transition)
        self.times = CycleTimes()
        rw = sc.rate_warning  # skipped periods over a window: degraded control (warned, flagged, counted)
        self.rate = RateWatch(int(round(rw.window / period)), rw.skipped_fraction, int(round(rw.log_every / period)))

        self.cycle_no = -1  # index of the present cycle (lockstep: the unwrapped Sync cycle)
        self._run_state: State | None = None  # the state when close() began
        self.first_cycle: int | None = None  # cycle_no of the first cycle run (a duration counts from it)
        self.t = 0.0
        self.cycles_run = 0
        self._t_div, self._t_end = exact_time_divisor(period)  # t = round(cycle * period, 12), exactly, cheaply
        self.overruns = 0
        self.late_wakeups = 0  # wall clock: wake-ups at least one period late (skipped ahead, not faults)
        self.tau_out = 0.0  # torque sent in the last DriveCmd
        self.i_out = 0.0
        self.motor_mode = MotorMode.OFF
        self.clutch_mode = ClutchMode.RELEASE
        self._ramp_step = 0.0
        self._i_hold = 0.0  # the coil current a held clutch keeps
        self.driving = False
        self.en = safety.Enabling()  # RUNNING entered, waiting for the drivers to report ENABLED
        self._init_cycle: int | None = None
        setup = drive_setup(self.profile, lambda: ProfileIO(link.send_frame, link.poll_frame, self.peer), mon, link.rx,
                            self.encoder_drive)
        self.resets = ResetProcedure(self.sm, mon, link, self.lim, self._own_cause, self._reset_accepted, setup)
        self._run_req = False
        self.run_wanted = self.enable_mode == "auto"
        self._stop_reason = ""
        self._lost_time = False
        self._sup_request = SupervisorRequest.NONE
        self._last_sync_wall = self._first_wall = perf()
        self._log_next = 0
        self._wd_next = 0.0
        self._wd_on = self.notifier.watchdog_interval is not None  # sd_notify's watchdog asked for
        self.started = False
        self.closed = False
        self.end_reason = ""

    @property
    def strategy(self):
        return self.ctrl.strategy

    @property
    def cmap(self):
        return self.ctrl.cmap

    @property
    def excitation(self):
        return self.ctrl.excitation

    @property
    def e2e_failures(self) -> int:
        """Frames refused for an E2E reason (CRC, counter, length, range) so far."""
        return self.mon.e2e_failures

    @property
    def state(self) -> State:
        return self.sm.state

    @property
    def fault(self) -> Fault:
        return self.sm.fault

    # ------------------------------------------------------------------------------------------------
    # external requests (signal handlers, the CLI, the bench): flags, acted on at the next cycle

    def request_reset(self, source: str = "reset requested") -> None:
        self.resets.request(source)

    def request_run(self, source: str = "run requested") -> None:
        self._run_req = source or "run requested"

    def request_stop(self, reason: str = "stop requested") -> None:
        """Stop driving (ramp to zero torque, READY); with enable auto the service stays stopped."""
        self.run_wanted = False
        self._stop_reason = reason

    # ------------------------------------------------------------------------------------------------
    # life cycle

    def start(self) -> None:
        if self.started:
            return
        self.started = True
        # the drives' set-up (SDO, NMT, ...: a profile's, an encoder drive's): before the loop, bounded
        open_drives(self.profile, self.encoder_drive, ProfileIO(self.link.send_frame, self.link.poll_frame, self.peer),
                    self.mon, self.link.route)
        self.recorder.open()
        self.times.summary()  # the first numpy percentile call is slow (lazy set-up): not inside the loop
        log.info("service: %s clock, %g Hz, strategy %s, reference %s, enable %s, clutch safe state %s",
                 self.mode, 1.0 / self.period, self.ctrl.describe(),
                 self.reference.describe(), self.enable_mode, self.cfg.clutch.safe_state)
        log.info("state INIT: bus up, config valid, waiting to hear from every driver (%s)",
                 ", ".join(self.mon.watch))
        self._first_wall = self._last_sync_wall = self.perf()

    def close(self, reason: str = "") -> RunSummary:
        """Final frames (torque off, drivers disabled, heartbeat), telemetry closed, timing report logged."""
        if reason:
            self.end_reason = reason
        if not self.closed:
            self.closed = True
            self._run_state = self.sm.state
            if self.sm.state == State.RUNNING:
                self.sm.stop(f"service exit: {self.end_reason or 'closed'}")
            self._final_frames()
            self.telemetry.flush()
            self.telemetry.close()
            if self.can_log is not None:
                try:
                    self.can_log.close()
                except Exception:  # pragma: no cover - best effort on exit
                    pass
            log.info("timing: %s", self.times.report(self.overruns, late_wakeups=self._wakeups()))
            if self.profile is not None and self.profile.ignored:  # the drive's frames it could not use
                log.info("motor drive: frames ignored: %s", dict(self.profile.ignored))
            self.notifier.stopping(f"{self.state.name} {self.fault.name}")
        return self.summary()

    def summary(self) -> RunSummary:
        state = self.state  # after close(): the state the drivers were left in (a RUNNING service stops)
        return RunSummary(self.mode, self.cycles_run, self.t, self.perf() - self._first_wall, self.overruns,
                          state.name, self.fault.name, self.end_reason or "running",
                          self.times.report(self.overruns, late_wakeups=self._wakeups()),
                          [(a.name, b.name, r) for a, b, r in self.sm.transitions], self.rx.totals(),
                          self.link.send_errors, self.telemetry.rows,
                          (self._run_state or state).name, self.late_wakeups, self.rate.summary(self.period),
                          self.rate.degraded_windows, self.rate.windows)

    def _wakeups(self) -> int | None:
        return self.late_wakeups if self.mode == "wall" else None

    def _final_frames(self) -> None:
        """Torque off and the drivers told to disable (a clutch held in its safe state stays enabled: its
        own command watchdog then applies its safe reaction)."""
        if self.cycles_run == 0:
            return
        self.tau_out = 0.0
        self.link.final(self.sm.state, self.sm.fault, self.safe_hold)

    # ------------------------------------------------------------------------------------------------
    # the cycle

    def cycle(self, tick: Tick | None = None) -> bool:
        """One read / update / write pass.

        Wall clock: ``tick`` from WallClock.wait(). Lockstep: no tick; the cycle is the Sync frame found in
        the RX queue; without one nothing is sent and False is returned (after ``lockstep_timeout`` wall
        seconds without a Sync: lost time, the safe state is commanded)."""
        perf = self.perf
        t0 = perf()
        if tick is None and self._wall:
            raise HilError("wall clock: cycle() needs a tick (WallClock.wait())")
        if not self.started:
            self.start()
        link = self.link
        if tick is not None and self.sync_out:
            link.send_sync(tick.cycle)
        link.read()
        if tick is None:
            sync = link.take_sync()
            if sync is None:
                self._no_sync(t0)
                return False
            self._last_sync_wall = t0
            cycle, late = sync
            if self.cycle_no >= 0 and cycle > self.cycle_no + 1:
                link.syncs_skipped += cycle - self.cycle_no - 1
            rw = self.rate
            if not rw.start <= cycle < rw.next:  # a window of the rate watch closes: the Syncs missed before
                self._rate_window(cycle, link.syncs_skipped)
        else:
            cycle = tick.cycle
            late = tick.late
            rw = self.rate
            if not rw.start <= cycle < rw.next:  # ... the periods skipped before this tick (its own: the next's)
                self._rate_window(cycle, self.overruns)
            self.overruns = tick.overruns
            self.late_wakeups = tick.late_wakeups
        if self.first_cycle is None:
            self.first_cycle = cycle
        self.cycle_no = cycle
        self.t = t = cycle / self._t_div if 0 <= cycle < self._t_end else round(cycle * self.period, 12)
        self.h, self.fb = self.mon.observe(cycle)
        if self._heat is not None:  # the clutch heat from the frames' values, every cycle (ctrl.observe inlined)
            self._heat.observe(self.mon.estimator.meas or self.fb)
        t1 = perf()
        # monitor + update
        self._monitor(cycle, late, tick)
        self._requests_in(cycle)
        cmd = self._update(cycle, t)
        t2 = perf()
        self._write(cycle)
        t3 = perf()
        self.cycles_run += 1
        tr, tu, tw = t1 - t0, t2 - t1, t3 - t2
        self.times.record(tr, tu, tw, late)
        self._housekeeping(cycle, t, cmd, late, tr, tu, tw, t3)
        return True

    # --- read ---------------------------------------------------------------------------------------

    def _on_supervisor(self, frame: SupervisorRef) -> None:
        self.mon.take_supervisor(frame)
        req = frame.supervisor_request
        prev = self._sup_request
        self._sup_request = req
        if self.supervisor_source:
            self.reference.on_frame(frame)
        if req != prev:
            if req == SupervisorRequest.FAULT_RESET:
                self.request_reset("SupervisorRef FAULT_RESET")
            elif req == SupervisorRequest.RUN:
                self.run_wanted = True
                self.request_run("SupervisorRef RUN")
            elif req == SupervisorRequest.STOP:
                self.request_stop("SupervisorRef STOP")

    # --- monitor: the fault policy's decisions (hil.service.safety), applied -------------------------

    def _monitor(self, cycle: int, late: float, tick: Tick | None) -> None:
        sm = self.sm
        h = self.h
        st = sm.state
        if st in safety.LATCHED:
            self.resets.progress(cycle, h)
            return
        link = self.link
        # lost time: how far behind its deadline the cycle is now, after its read (a stop mid-cycle counts)
        if tick is not None:
            trip = safety.time_and_bus(tick.lag(), tick.overruns, link.failing, link.failing_cycles, self.lim)
        elif link.failing:  # lockstep: no lost time to judge here (no Sync: _no_sync), the bus only when failing
            trip = safety.time_and_bus(None, 0, True, link.failing_cycles, self.lim)
        else:
            trip = None
        if trip is None and st == INIT:
            if self._init_cycle is None:
                self._init_cycle = cycle
            if self.resets.start_until != -1:
                self.resets.start_step(cycle, h, self._init_cycle)
            ready = safety.init_check(h, cycle - self._init_cycle, self.lim)
            if ready is True:
                sm.drivers_ready("every driver heard from and READY, encoder OK")
                st = sm.state
            elif ready is False:
                return
            else:
                trip = ready
        if trip is None:
            trip = safety.drive_check(st, h, cycle, self.en, self.lim, self._heat.over if self._heat is not None else "")
        if trip is not None:
            self._trip(trip)

    def _trip(self, trip: safety.Trip) -> None:
        if self.sm.trip(trip.fault, trip.reason):
            self._stop_driving(trip.immediate)
            if self.enable_mode == "command":
                self.run_wanted = False
            self.resets.cancel()
            self._lost_time = trip.immediate

    def _no_sync(self, now: float) -> None:
        """Lockstep without a Sync in the queue: after lockstep_timeout wall seconds, lost time."""
        trip = safety.lockstep_silence(self.link.sync_cycle, now - self._last_sync_wall, self.lim,
                                       answered=self.cycles_run >= 2)
        if trip is None:
            return
        st = self.sm.state
        if st in safety.LATCHED and self._lost_time:
            return
        # no cycle ran: the latest frames as they are (no freshness bookkeeping)
        self.h, self.fb = self.mon.health(self.cycle_no), self.mon.feedback(self.cycle_no)
        if st in safety.LATCHED and trip.fault == Fault.BUS:
            log.warning("%s (already latched %s)", trip.reason, self.sm.fault.name)
            self._stop_driving(True)
        else:
            self._trip(trip)
        self._lost_time = True
        # the safe command goes out at once: no time base to ramp on
        self.tau_out = 0.0
        self._ramp_step = 0.0
        self._safe_outputs()
        self.sm.stopped_safely("torque off at once (lost time), clutch in its safe state")
        self._write(self.cycle_no)
        self.telemetry.flush()

    # --- reset / run / stop requests ----------------------------------------------------------------

    def _own_cause(self) -> str:
        no_sync = self.mode == "lockstep" and self._lost_time and \
            self.perf() - self._last_sync_wall > 2 * self.period + 0.05
        return safety.present_causes(self.h, self.lim, no_sync=no_sync, failing=self.link.failing,
                                     heat=self.ctrl.heat_cause())

    def _requests_in(self, cycle: int) -> None:
        sm = self.sm
        if self._sup_request != SUP_NONE and self.mon.supervisor_silent(cycle):
            self._sup_request = SupervisorRequest.NONE  # after its silence, the supervisor's next request is an edge
        if self.resets.requested:
            self.resets.take_request(cycle, self.h)
        if self._run_req:
            source, self._run_req = self._run_req, False
            self.run_wanted = True
            if sm.state != State.READY:
                log.info("%s: noted (state %s)", source, sm.state.name)
        if self._stop_reason:
            if sm.state == RUNNING:
                sm.stop(self._stop_reason)
                self._stop_driving(False)
            self._stop_reason = ""
        if sm.state == READY and self.run_wanted and self.reference.ready() and not self.h.supervisor:
            if sm.run("enable auto" if self.enable_mode == "auto" else "run requested"):
                n = self.lim.enable_cycles
                self.en = safety.Enabling(True, cycle + n, cycle + n)

    def _reset_accepted(self, cycle: int) -> None:
        """The service's part of an accepted reset (hil.service.reset: the monitor's and the link's are done)."""
        self._lost_time = False
        if self.sm.reset(None):
            self._init_cycle = cycle
            self.ctrl.reset()

    # --- update -------------------------------------------------------------------------------------

    def _stop_driving(self, immediate: bool) -> None:
        self.driving = False
        self.en.active = False
        if self.h.clutch_state is not None:  # a ClutchFb came: hold its current
            self._i_hold = self.fb.i_clutch
        self.tau_out, self._ramp_step = safety.ramp_step(self.tau_out, self.ramp_cycles, immediate)

    def _update(self, cycle: int, t: float) -> Command | None:
        sm = self.sm
        if self.en.active and sm.state == RUNNING and self.h.motor_state == ENABLED:
            self.en.active = False
            self.driving = True
            self.ctrl.reset()
            log.info("drivers enabled at t = %.4f s: %s in control", t, self.ctrl.describe())
        if self.driving and sm.state == RUNNING:
            return self._drive(cycle, t)
        # not driving: ramp the torque to zero, clutch safe
        self.tau_out = safety.ramped(self.tau_out, self._ramp_step)
        self._safe_outputs()
        if self.tau_out == 0.0 and sm.state == State.FAULT:
            sm.stopped_safely(f"torque at zero, clutch {'held' if self.safe_hold else 'released'}")
        return None

    def _safe_outputs(self) -> None:
        self.motor_mode, self.clutch_mode, self.i_out = safety.safe_outputs(self.tau_out, self.safe_hold, self._i_hold)

    def _drive(self, cycle: int, t: float) -> Command | None:
        fb = self.fb
        try:
            cmd, i_sp = self.ctrl.update(cycle, t, fb)
            tau = safety.limited_torque(self.p, cmd.tau_m, i_sp, fb.w_m)
        except Exception as exc:  # a strategy must never take the loop down: latch, ramp, safe clutch
            self._trip(safety.Trip(Fault.INTERNAL, f"{self.ctrl.describe()}: {type(exc).__name__}: {exc}"))
            return self._update(cycle, t)
        self.tau_out = tau
        self.i_out = i_sp
        self.motor_mode = TORQUE
        self.clutch_mode = CURRENT
        return cmd

    # --- write --------------------------------------------------------------------------------------

    def _write(self, cycle: int) -> None:
        sm = self.sm
        st, tau, i, mm, cm = sm.state, self.tau_out, self.i_out, self.motor_mode, self.clutch_mode
        rs = self.resets
        req = safety.driver_requests(st, self.h, tau, self.safe_hold, rs.deadline is not None, rs.start_targets)
        self.link.write(cycle, req, st, sm.fault, mm, cm, tau, i)
        self.mon.estimator.commanded(mm, cm, tau, i)  # the monitor's commanded(), without its pass-through call

    # --- housekeeping -------------------------------------------------------------------------------

    def _on_transition(self, old: State, new: State, reason: str) -> None:
        self.link.heartbeat_due()
        self.telemetry.flush()
        self.notifier.status(f"{new.name}" + (f" {self.sm.fault.name}" if self.sm.fault != Fault.NONE else "")
                             + f": {reason}")

    def _rate_window(self, cycle: int, skipped: int) -> None:
        """A window of the rate watch closed (once per service.rate_warning.window): the CtrlDiag flag, and
        at most once per log_every one warning line saying what to do."""
        rw = self.rate
        if rw.close(cycle, skipped):
            log.warning("control rate degraded: %.1f %% of the control periods skipped in the last %g s (over "
                        "%g %%; %d degraded window(s) since the last such line): this loop does not keep %g Hz "
                        "on this machine and the strategy's tuning assumes it does; give it real-time scheduling "
                        "(hil run --priority 80 --lock-memory, optionally --cpu 1 --spin-us 100; the systemd unit "
                        "does) or take other work off this machine (README; service.rate_warning)",
                        rw.last * 100, rw.window * self.period, rw.fraction * 100, rw.reported(), 1 / self.period)
        self.link.diagnostics.rate_degraded = 1 if rw.degraded else 0

    def _housekeeping(self, cycle: int, t: float, cmd: Command | None, late: float, tr: float, tu: float,
                      tw: float, now: float) -> None:
        tau = self.tau_out
        cols = command_columns(cmd, self.open_loop, tau)
        _, c_cmd, T_hat, status, solve = cols
        w_ref, T_L = self.ctrl.reference_of(cycle, t, T_hat)
        sm, overruns = self.sm, self.overruns
        if cycle >= self.adaptation.due:  # the estimator's factors reported, and with on used (every period)
            self.adaptation.refresh(cycle)
        self.recorder.record(t, cycle, w_ref, T_L, cols, self.fb, self.h, tau, self.i_out, sm.state, sm.fault, late,
                             tr, tu, tw, overruns, self.mon.estimator, self.ctrl.heat_view)
        self.link.note(status, w_ref, T_hat, c_cmd, late, solve, tr + tu + tw, overruns)  # CtrlDiag, CtrlTiming
        if self._wd_on:
            self._feed_watchdog(now)
        if self.cycles_run >= self._log_next:
            if self.cycles_run > 1 and log.isEnabledFor(logging.INFO):
                # about 0.3 ms once per log_every, after this cycle's command is out
                log.info("timing (last %d cycles): %s", self.log_every,
                         self.times.report(self.overruns, last=self.log_every, late_wakeups=self._wakeups()))
            self._log_next = self.cycles_run + self.log_every

    # ------------------------------------------------------------------------------------------------
    # for the blocking loops (hil.service.loops)

    def run(self, stop: StopFlag | None = None, *, cycles: int | None = None,
            duration: float | None = None) -> RunSummary:
        """Run until ``stop`` is set, ``cycles`` cycles have run or ``duration`` service seconds have passed;
        then stop driving (torque ramped to zero), send the final frames and close (hil.service.loops)."""
        return loops.run(self, stop, cycles=cycles, duration=duration)

    def mark_start(self) -> None:
        """The loop's clock starts now (the summary's wall time counts from here)."""
        self._first_wall = self.perf()

    def wait_sync(self, timeout: float) -> bool:
        """Lockstep: block up to ``timeout`` s for the time master's next Sync."""
        return self.link.wait_sync(timeout, self.perf)

    def time_master_lost(self) -> str:
        """Lockstep: why the run must end for want of a time master ("" while it is there or the clock is the
        wall): no Sync for time_master_timeout wall seconds, before the first or since the last."""
        if self.mode != "lockstep":
            return ""
        return safety.time_master_gone(self.link.sync_cycle, self.perf() - self._last_sync_wall, self.lim)

    def idle(self) -> None:
        """Lockstep, no Sync this wake-up: lost time after lockstep_timeout; the sd_notify watchdog fed."""
        self._no_sync(self.perf())
        self._feed_watchdog(self.perf())

    def _feed_watchdog(self, now: float) -> None:
        """sd_notify WATCHDOG=1 from the loop itself, every watchdog interval."""
        nt = self.notifier
        if nt.watchdog_interval is not None and now >= self._wd_next:
            nt.watchdog()
            self._wd_next = now + nt.watchdog_interval

    @property
    def stopped(self) -> bool:
        """Not driving and the torque command at zero (a stop's ramp is done)."""
        return not self.driving and self.tau_out == 0.0

