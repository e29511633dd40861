"""`firmware-sim`: the virtual drive hardware as its own process, on a CAN bus.

    firmware-sim --config configs/paper-viscous.yaml --serve-remote 54701
        hosts a python-can-remote server on ws://127.0.0.1:54701/ sharing the simulator's in-process
        virtual channel; the controller connects with interface remote, channel ws://127.0.0.1:54701/
    firmware-sim --config C --scenario S --interface socketcan --channel vcan0 --clock realtime

The scenario gives the load profile, the initial speeds and the `faults:` list (its open_loop and
reference are the controller's business). Clock: lockstep (the simulator is the time master: Sync after
each period's feedback, waits for the DriveCmd) or realtime (frames at their DBC cycle times); default
from the config's service.clock (wall -> realtime), else lockstep. Every state transition of a driver
or the encoder node is one log line on stderr; SIGINT and SIGTERM stop at the next cycle, flush the
optional CAN log and print a summary. A line "firmware-sim: ready ..." on stdout says the bus is up;
with --serve-remote the clock starts when the first client has connected (--no-wait: at once).
"""

from __future__ import annotations

import argparse
import logging
import signal
from typing import Any

from hil.cli_common import MAX_DURATION, Parser, add_recording_options, number_arg, rotation_args, run_reporting, \
    setup_logging


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="firmware-sim", description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="YAML config of the motor/clutch pair (its drivers: section too)")
    p.add_argument("--scenario", help="YAML scenario: load, initial speeds, faults")
    p.add_argument("--clock", choices=("lockstep", "realtime"), help="time mode (default: from service.clock)")
    p.add_argument("--interface", help="python-can interface (default: the config's can.interface)")
    p.add_argument("--channel", help="bus channel (default: the config's can.channel)")
    p.add_argument("--allow-remote-host", action="store_true",
                   help="a remote or socketcand host on another machine is allowed (can.allow_remote_host)")
    p.add_argument("--serve-remote", type=int, metavar="PORT",
                   help="host a python-can-remote server on 127.0.0.1:PORT (0: any free port) sharing the "
                        "simulator's virtual channel")
    p.add_argument("--duration", type=float, help="simulated seconds to run (default: the scenario's; none: "
                                                  "until SIGINT/SIGTERM)")
    p.add_argument("--forever", action="store_true", help="ignore the scenario's duration")
    p.add_argument("--sync", action="store_true", help="realtime: send the Sync frame every period too")
    p.add_argument("--no-wait", action="store_true",
                   help="with --serve-remote: start at once instead of when the first client connects")
    p.add_argument("--command-timeout", type=float,
                   help="lockstep: wall s to wait for a DriveCmd before stepping without (0: forever; default "
                        "drivers.lockstep.command_timeout)")
    p.add_argument("--can-log", metavar="FILE", help="record every frame sent and received (python-can formats: "
                                                     ".asc .blf .log .csv .trc; .mf4 with the mdf extra)")
    add_recording_options(p)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings only (no transition lines)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging("firmware_sim", "firmware-sim", verbose=args.verbose, quiet=args.quiet)
    # the bridge's and the recorder's lines (hil.protocol) in the same form
    setup_logging("hil.protocol", "firmware-sim", verbose=args.verbose, quiet=args.quiet)
    return run_reporting("firmware-sim", lambda: _run(args))


def _rx_ids(cfg: Any) -> list[int]:
    """The frame ids the drivers and the encoder node receive (the bus's receive filter)."""
    from hil.protocol.codec import get_codec

    from firmware_sim.profiles import drive_ids, encoder_drive_ids

    codec = get_codec(cfg.can.dbc or None)
    return sorted({s.frame_id for s in codec.received_by("MotorDriver", "ClutchDriver", "Encoder")} | drive_ids(cfg)
                  | encoder_drive_ids(cfg))


def _run(args: Any) -> int:
    import can

    from firmware_sim.hardware import VirtualHardware
    from firmware_sim.runtime import StopFlag, install_signal_handlers, run_lockstep, run_realtime
    from firmware_sim.transport import RemoteBridge, open_bus
    from hil.config import load_config
    from hil.errors import ConfigError, HilError
    from hil.protocol.fit import reference_problems
    from hil.protocol.recording import CanRecorder, Rotation, check_log_path, fresh_path
    from hil.scenario import load_scenario
    from hil.settings.can import with_overrides

    log = logging.getLogger("firmware_sim")
    cfg = load_config(args.config)
    problems = reference_problems(cfg.can, cfg.source)
    if problems:
        raise ConfigError(problems)
    scn = load_scenario(args.scenario) if args.scenario else None
    faults = scn.faults if scn is not None else ()
    clock = args.clock or ("realtime" if cfg.service.clock == "wall" else "lockstep")
    number_arg(args.duration, "--duration", lo=0.0, lo_open=True, hi=MAX_DURATION, unit="s (without it: the "
                                                                                       "scenario's, or until SIGTERM)")
    number_arg(args.command_timeout, "--command-timeout", lo=0.0, hi=3600.0, unit="s (0: wait for ever)")
    if args.serve_remote is not None and not 0 <= args.serve_remote <= 65535:
        raise HilError(f"--serve-remote = {args.serve_remote}: must be a port 0..65535")

    lockstep = clock == "lockstep"
    rotation = Rotation(*rotation_args(args))
    recorder = None
    if args.can_log:
        check_log_path(args.can_log)  # before the bus opens: a bad path or a missing extra is one line
        path = fresh_path(args.can_log, args.overwrite)  # never over an earlier recording
        if str(path) != args.can_log:
            log.info("CAN log: %s holds an earlier recording: writing %s (--overwrite to replace it)",
                     args.can_log, path)
        # lockstep: frames at simulated time (+ the recording's epoch); real time: at the wall clock
        recorder = CanRecorder(path, simulated=lockstep, rotation=rotation)
    host = bus = None
    stop = StopFlag()
    restore = None
    stats = None
    try:
        if args.serve_remote is not None:
            if args.interface not in (None, "virtual"):
                raise HilError(f"--serve-remote shares an in-process virtual channel: --interface {args.interface} "
                               "cannot be used with it")
            channel = args.channel or (cfg.can.channel if cfg.can.interface == "virtual" else "hil0")
            bus = open_bus(cfg.can, interface="virtual", channel=channel, fast_virtual=True)
            host = RemoteBridge(channel=channel, port=args.serve_remote, bitrate=cfg.can.bitrate)
            where = host.url
        else:
            can_cfg = with_overrides(cfg.can, args.interface, args.channel, args.allow_remote_host)
            bus = open_bus(can_cfg, receive_ids=_rx_ids(cfg))
            where = f"{args.interface or cfg.can.interface}:{args.channel or cfg.can.channel}"
            if (args.interface or cfg.can.interface) == "virtual":
                log.warning("the virtual bus is in-process only: no other process can reach it (use --serve-remote)")

        hw = VirtualHardware(cfg, bus, scn, lockstep=lockstep)
        if host is not None:
            host.clock = lambda: hw.t  # the clients' share of the bus per second of the simulation's own time
        if recorder is not None:
            if lockstep:
                def tap(msg: can.Message, rx: bool) -> None:
                    recorder.write_at(hw.t, msg, tx=not rx)
            else:
                def tap(msg: can.Message, rx: bool) -> None:
                    recorder.write(msg, tx=not rx)

            hw.tap = tap
        duration = args.duration
        if duration is None and scn is not None and not args.forever:
            duration = scn.duration
        cycles = round(duration / hw.period) if duration is not None else None

        restore = install_signal_handlers(stop)
        print(f"firmware-sim: ready: {clock} on {where}, config {cfg.name}, {1.0 / hw.period:g} Hz"
              + (f", scenario {scn.name}" if scn is not None else "")
              + (f", {len(faults)} faults" if faults else ""), flush=True)
        log.info("%s on %s, period %g ms%s", clock, where, hw.period * 1e3,
                 f", until t = {duration:g} s" if duration is not None else ", until SIGINT/SIGTERM")
        if host is not None and not args.no_wait:
            # nobody can talk to the drives before a client connects: the clock (and, in lockstep, the
            # first Sync) starts when the first one has
            log.info("waiting for a client on %s", host.url)
            while host.clients == 0 and not stop:
                stop.wait(0.01)
        if clock == "lockstep":
            stats = run_lockstep(hw, cycles=cycles, stop=stop, command_timeout=args.command_timeout)
        else:
            stats = run_realtime(hw, cycles=cycles, stop=stop, send_sync=args.sync)
    finally:
        # the handlers stay until the log is flushed and the bus closed: a second SIGTERM (or an impatient
        # Ctrl-C) during the shutdown only sets the flag again instead of killing the process mid-flush
        try:
            if recorder is not None:
                recorder.close()  # flushes: nothing recorded is lost on SIGINT/SIGTERM
            if host is not None:
                host.close()
            if bus is not None:
                bus.shutdown()
            if stats is not None:
                why = f" ({stop.reason})" if stop else ""
                log.info("stopped%s at t = %.3f s; %s", why, hw.t, stats.summary(hw.period))
                st = hw.stats()
                failures = {k: v for k, v in st.rx_failures.items() if v}
                log.info("frames sent %s, received %d, commands %d, rx failures %s, injected drops %d",
                         dict(st.sent), st.received, st.commands, failures or "none", st.dropped)
                if recorder is not None:
                    log.info("CAN log: %s (%d frames)", ", ".join(map(str, recorder.paths)), recorder.count)
        finally:
            if restore is not None:
                restore()
                if stop:  # a stop signal began the shutdown: later ones are ignored until the process has exited
                    for sig in (signal.SIGTERM, signal.SIGINT):
                        signal.signal(sig, signal.SIG_IGN)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
