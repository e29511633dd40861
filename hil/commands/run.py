"""`hil run`: the controller service on a CAN bus (what runs on the drive-controller PC).

    hil run --config C --speed 30                      # hold 30 rad/s at the output
    hil run --config C --scenario S --telemetry run.csv
    hil run --config C --supervisor                     # the reference comes in SupervisorRef frames
    hil run --config C --supervisor hold                # ... and a silent supervisor does not stop the drive
    hil run --config C --scenario S --clock lockstep --interface remote --channel ws://127.0.0.1:54701/

Signals: SIGTERM / SIGINT stop (torque ramped to zero, drivers disabled, telemetry flushed, exit 0);
SIGUSR1 resets a latched fault (accepted only once its cause is gone); SIGUSR2 is a run request
(service.enable: command). Under systemd (Type=notify) READY=1 is sent once the config is valid and the
bus is up, WATCHDOG=1 from the control loop itself. Exit status: 0 clean stop, 2 user error (bad
config, bus, arguments: one line each), 3 stopped with a fault still latched (also a lockstep run that
ended because its time master was silent for service.watchdog.time_master_timeout).
"""

from __future__ import annotations

import logging
import os
import signal
from dataclasses import replace
from typing import Any

from hil.cli_common import MAX_DURATION, EXIT_FAULT_LATCHED, add_recording_options, number_arg, rotation_args, \
    setup_logging
from hil.errors import ConfigError, HilError

REQUIRES = ("hil.service",)


def _setup_logging(args: Any) -> None:
    setup_logging("hil", "hil", verbose=args.verbose, quiet=args.quiet)


def _reference(args: Any, cfg: Any):
    from hil.service.reference import ConstantReference, ScenarioReference, SupervisorReference

    if args.scenario:
        from hil.scenario import load_scenario

        return ScenarioReference(load_scenario(args.scenario))
    if args.speed is not None:
        speed_max = cfg.motor.speed_max
        if not abs(args.speed) <= speed_max:
            raise HilError(f"--speed {args.speed:g}: must be within +-motor.speed_max ({speed_max:g} rad/s)")
        return ConstantReference(args.speed)
    return SupervisorReference(hold=args.supervisor == "hold")


def _config(args: Any):
    from hil.config import load_config
    from hil.protocol.codec import get_codec
    from hil.protocol.fit import config_problems
    from hil.settings.can import with_overrides

    cfg = load_config(args.config)
    sc = cfg.service
    changes = {}
    if args.clock:
        changes["clock"] = args.clock
    if args.enable:
        changes["enable"] = args.enable
    rt = sc.realtime
    rt_changes = {}
    if args.priority is not None:
        if not 0 <= args.priority <= 99:
            raise HilError(f"--priority {args.priority}: must be 0..99 (0 = normal scheduling)")
        rt_changes["priority"] = args.priority
    if args.cpu is not None:
        rt_changes["cpu"] = args.cpu
    cpu = rt_changes.get("cpu", rt.cpu)
    ncpu = os.cpu_count() or 1
    if not -1 <= cpu < ncpu:
        what = "--cpu" if "cpu" in rt_changes else f"{cfg.source}: service.realtime.cpu ="
        raise HilError(f"{what} {cpu}: must be -1 (any CPU) or a CPU of this machine, 0..{ncpu - 1}")
    if args.lock_memory:
        rt_changes["lock_memory"] = True
    if args.spin_us is not None:
        if not 0 <= args.spin_us < 0.5e6 / sc.rate_hz:
            raise HilError(f"--spin-us {args.spin_us}: must be 0 .. half the control period "
                           f"({0.5e6 / sc.rate_hz:g} us)")
        rt_changes["spin_us"] = args.spin_us
    if rt_changes:
        changes["realtime"] = replace(rt, **rt_changes)
    if changes:
        cfg = replace(cfg, service=replace(sc, **changes))
    # --interface / --channel: the config's transport rule (loopback unless allowed), one line naming the flag
    cfg = replace(cfg, can=with_overrides(cfg.can, args.interface, args.channel, args.allow_remote_host))
    codec = get_codec(cfg.can.dbc or None)
    from hil.service.limits import nesting_problems

    problems = config_problems(cfg, codec) + [p.removeprefix(f"{cfg.source}: ") for p in nesting_problems(cfg, codec)]
    if problems:
        raise ConfigError([f"{cfg.source}: {line}" for line in problems])
    return cfg


def _build_ahead(cfg: Any, strategy: str, notifier: Any, log: logging.Logger) -> None:
    """Before the bus is opened: build (or load from the compile cache) what the strategy needs, telling
    systemd to extend the start timeout meanwhile (a cold predictive solver: 15-35 s; `hil build` ahead)."""
    from hil import codegen
    from hil.control.factory import build_for_run

    before = codegen.compiles()
    with notifier.extending_start(f"building the compiled code of {strategy} (first start; `hil build` ahead)",
                                  needed=lambda: codegen.compiles() > before):
        (report,) = build_for_run(cfg, [strategy])  # each compile is one log line (hil.codegen)
        from hil.service.estimator import build_ahead

        build_ahead(cfg)  # the feedback estimator's step (service.estimator)
    if report.note:
        log.info("%s: %s", strategy, report.note)


def _fresh(path: str, overwrite: bool, what: str, log: logging.Logger) -> str:
    """Where a recording asked for at ``path`` goes: never over an earlier one (recording.fresh_path)."""
    from hil.protocol.recording import fresh_path

    chosen = str(fresh_path(path, overwrite))
    if chosen != str(path):
        log.info("%s: %s holds an earlier recording: writing %s (--overwrite to replace it)", what, path, chosen)
    return chosen


def _run(args: Any) -> int:
    _setup_logging(args)
    log = logging.getLogger("hil.service")
    cfg = _config(args)
    reference = _reference(args, cfg)
    number_arg(args.duration, "--duration", lo=0.0, lo_open=True, hi=MAX_DURATION, unit="s (without it: until "
                                                                                       "SIGTERM)")
    number_arg(args.cycles, "--cycles", lo=1, hi=MAX_DURATION * cfg.service.rate_hz)
    duration = args.duration
    if duration is None and reference.duration is not None and not args.forever:
        duration = reference.duration

    from hil.protocol.bus import open_bus
    from hil.protocol.codec import get_codec
    from hil.protocol.recording import CanRecorder, Rotation, check_log_path
    from hil.service.notify import Notifier
    from hil.service.service import Service, StopFlag
    from hil.service.telemetry import NullTelemetry, telemetry_sink

    notifier = Notifier()  # (an error before the loop ends the process: its socket closes with it)
    _build_ahead(cfg, args.strategy or cfg.control.strategy, notifier, log)
    ep_ids = get_codec(cfg.can.dbc or None).endpoint_for(cfg.can, "Controller").rx_ids
    rotation = Rotation(*rotation_args(args))
    can_log = telemetry_path = None
    if args.can_log:
        check_log_path(args.can_log)  # before any file is opened: one line (e.g. .mf4 without asammdf)
        can_log = _fresh(args.can_log, args.overwrite, "CAN log", log)
    if args.telemetry:
        telemetry_path = _fresh(args.telemetry, args.overwrite, "telemetry", log)
    flush_rows = max(1, int(round(cfg.service.flush_every * cfg.service.rate_hz)))
    telemetry = telemetry_sink(telemetry_path, flush_rows, rotation) if telemetry_path else NullTelemetry()
    recorder = CanRecorder(can_log, rotation=rotation) if can_log else None
    # kernel filters where the kernel filters (socketcan); elsewhere python-can filters in software and its
    # recv(0) stops at the first dropped frame, so every frame is read and the Receiver ignores the others
    receive_ids = ep_ids if cfg.can.interface == "socketcan" else None
    if receive_ids is not None:  # and the motor drive's profile's (hil.protocol.profile; none for native)
        from hil.protocol.profile import profile_class

        cls = profile_class(cfg.drivers.motor.protocol)
        receive_ids = set(receive_ids) | (cls.rx_ids_for(cfg) if cls is not None else set())
        from hil.protocol.encoder_drive import encoder_drive_class  # and the encoder drive's (none without one)

        enc = encoder_drive_class(cfg)
        receive_ids |= enc.rx_ids_for(cfg) if enc is not None else set()
    bus = open_bus(cfg.can, receive_ids=receive_ids)
    stop = StopFlag()
    previous: dict = {}
    try:
        svc = Service(cfg, bus, reference, strategy=args.strategy, telemetry=telemetry, can_log=recorder,
                      notifier=notifier)

        def on_stop(signum: int, frame: Any) -> None:
            stop.set(signal.Signals(signum).name)

        def on_reset(signum: int, frame: Any) -> None:
            svc.request_reset("SIGUSR1 reset")

        def on_run(signum: int, frame: Any) -> None:
            svc.request_run("SIGUSR2 run request")

        for sig, handler in ((signal.SIGTERM, on_stop), (signal.SIGINT, on_stop), (signal.SIGUSR1, on_reset),
                             (signal.SIGUSR2, on_run)):
            previous[sig] = signal.signal(sig, handler)
        summary = svc.run(stop, duration=duration, cycles=args.cycles)
    finally:
        # the handlers stay until the files are flushed and the bus closed: a second SIGTERM during the
        # shutdown only sets the stop flag again, it never skips the flush
        try:
            try:
                bus.shutdown()
            except Exception:  # pragma: no cover - best effort on exit
                pass
            if recorder is not None:
                recorder.close()
            notifier.close()
        finally:
            for sig, handler in previous.items():
                # a stop signal began the shutdown: later ones are ignored until the process has exited (Python
                # puts SIG_DFL back at its own exit for a handler of its own, not for SIG_IGN)
                stopping = stop and sig in (signal.SIGTERM, signal.SIGINT)
                signal.signal(sig, signal.SIG_IGN if stopping else handler)
    print(summary.line())
    print("timing: " + summary.timing)
    if summary.rate:
        print(summary.rate)
    if telemetry_path:
        parts = telemetry.mdf_paths() if hasattr(telemetry, "mdf_paths") else getattr(telemetry, "paths", [telemetry_path])
        print(f"telemetry: {', '.join(map(str, parts))} ({summary.telemetry_rows} rows)")
    if recorder is not None:
        print(f"CAN log: {', '.join(map(str, recorder.paths))} ({recorder.count} frames)")
    if svc.link.supervisor_ignored:
        print(f"SupervisorRef: {svc.link.supervisor_ignored} frames ignored (started without --supervisor)")
    failures = {k: v for k, v in summary.e2e.items() if v}
    if failures:
        print(f"E2E failures: {failures}")
    log.debug("transitions: %s", summary.transitions)
    return EXIT_FAULT_LATCHED if summary.fault != "NONE" else 0


def register(sub) -> None:
    from hil.settings.control import STRATEGIES

    p = sub.add_parser("run", help="run the controller service on a CAN bus (fixed rate, state machine, watchdogs)",
                       description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="YAML config of the motor/clutch pair (its service: section)")
    ref = p.add_mutually_exclusive_group(required=True)
    ref.add_argument("--scenario", help="reference (and load profile) from a scenario file")
    ref.add_argument("--speed", type=float, metavar="W", help="constant output speed reference, rad/s")
    ref.add_argument("--supervisor", nargs="?", const="watch", choices=("watch", "hold"),
                     help="reference, RUN, STOP and FAULT_RESET from the supervisor's SupervisorRef frame (without it "
                          "those frames are ignored); watch (default): a supervisor silent while running stops the "
                          "drive (STALE_FEEDBACK); hold: the drive keeps the last reference (one-shot `hil ctl`)")
    p.add_argument("--strategy", choices=STRATEGIES, help="strategy (default: the config's control.strategy)")
    p.add_argument("--clock", choices=("wall", "lockstep"), help="time mode (default: service.clock)")
    p.add_argument("--enable", choices=("auto", "command"), help="READY -> RUNNING by itself or on a run request")
    p.add_argument("--duration", type=float, metavar="S", help="service seconds to run (default: the scenario's; "
                                                               "else until SIGTERM/SIGINT)")
    p.add_argument("--forever", action="store_true", help="ignore the scenario's duration (hold its last value)")
    p.add_argument("--cycles", type=int, help="stop after this many cycles")
    p.add_argument("--telemetry", metavar="FILE", help="stream one row per cycle to this CSV file (units in "
                                                      "FILE.units.json); .mf4: ASAM MDF 4 with units (mdf extra)")
    p.add_argument("--can-log", metavar="FILE", help="record every frame at its bus time (python-can formats by "
                                                    "suffix: .blf .asc .log .csv .trc; .mf4 with the mdf extra)")
    add_recording_options(p)
    p.add_argument("--interface", help="python-can interface (default: can.interface)")
    p.add_argument("--channel", help="bus channel (default: can.channel), e.g. ws://127.0.0.1:54701/")
    p.add_argument("--allow-remote-host", action="store_true",
                   help="a remote (ws://HOST:PORT/) or socketcand host on another machine (a CAN gateway) is allowed "
                        "(can.allow_remote_host; the transport has no authentication: see the README)")
    p.add_argument("--priority", type=int, help="SCHED_FIFO priority 1..99, 0 = normal (default: service.realtime)")
    p.add_argument("--cpu", type=int, help="pin the loop to this CPU (default: service.realtime.cpu)")
    p.add_argument("--lock-memory", action="store_true", help="mlockall (default: service.realtime.lock_memory)")
    p.add_argument("--spin-us", type=int, help="busy-wait this many us before each deadline (default: "
                                               "service.realtime.spin_us)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    p.set_defaults(func=_run)
