"""`hil dbc`: the CAN contract at a glance: messages, cycle times, senders, bus load, config fit."""

from __future__ import annotations

import argparse
import math
from enum import IntEnum
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hil.protocol.codec import Codec
    from hil.settings.can import CanConfig

REQUIRES = ("hil.protocol",)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "dbc",
        help="list the DBC's messages, cycle times, senders and the bus load",
        description="List the messages of the DBC with cycle times, senders and receivers, and the worst-case "
                    "bus load at the configured bitrate and control rate. With --config, also check that the "
                    "config's torque, speed and current limits fit the DBC's ranges and resolutions. "
                    "With --decode, decode a recorded CAN log (.blf .asc .log ...) with the project's checks.",
    )
    p.add_argument("--config", "-c", metavar="C", help="motor/clutch config (YAML); default: built-in defaults")
    p.add_argument("--dbc", metavar="PATH",
                   help="DBC file (default: the config's can.dbc, else $HIL_DBC, else the shipped drive.dbc)")
    p.add_argument("--decode", metavar="LOG", help="decode a recorded CAN log instead of listing the messages")
    p.set_defaults(func=run)


def _fmt_ms(seconds: float | None) -> str:
    return "-" if not seconds else f"{seconds * 1000:g} ms"


def _listing(codec: Codec, can_cfg: CanConfig, rate: float, source: str) -> list[str]:
    from hil.protocol.busload import BUS_LOAD_LIMIT, bus_load

    load = bus_load(codec, can_cfg.bitrate, rate)
    lines = [f"{source}: {len(codec.messages)} messages; nodes: {', '.join(codec.nodes)}",
             "E2E: AUTOSAR profile 2 on every frame (byte 0 CRC8-H2F, byte 1 bits 0-3 counter)", ""]
    rows = [("id", "message", "len", "cycle", "send", "senders -> receivers", "bits", "load")]
    for f in load.frames:
        spec = codec.spec(f.name)
        cycle = _fmt_ms(spec.period(1.0 / rate)) + (" *" if spec.control_cycle else "")
        route = f"{'|'.join(f.senders)} -> {','.join(f.receivers)}"
        rows.append((f"0x{f.frame_id:03x}", f.name, str(f.length), cycle, spec.send_type, route, str(f.bits),
                     f"{100 * f.fraction:.2f}%"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    right = {2, 3, 6, 7}
    for r in rows:
        lines.append("  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     .rstrip())
    lines.append("")
    lines.append(f"* once per control cycle (service.rate_hz = {rate:g} Hz; GenMsgCycleTime is the 1 kHz default)")
    lines.append(f"bus load, worst-case bit stuffing, at {can_cfg.bitrate / 1000:g} kbit/s: "
                 f"{100 * load.fraction:.1f} % ({load.bits_per_s / 1000:.1f} kbit/s; limit "
                 f"{100 * BUS_LOAD_LIMIT:.0f} %) -> {'ok' if load.ok else 'TOO HIGH'}")
    return lines


def _show(value: Any, unit: str) -> str:
    if isinstance(value, IntEnum):
        return value.name
    if isinstance(value, float):
        return "SNA" if math.isnan(value) else f"{value:g}{' ' + unit if unit else ''}"
    return str(value)


def _decode(codec: Codec, path: str, can_cfg: CanConfig) -> int:
    from hil.protocol.recording import decode_log

    rx = codec.receiver_for(can_cfg)
    n = 0
    for fr in decode_log(path, codec, rx):
        n += 1
        name = fr.name or f"0x{fr.frame_id:x}"
        if fr.payload is not None:
            spec = codec.spec(fr.name)
            fields = " ".join(f"{s.name}={_show(getattr(fr.payload, s.name), s.unit)}" for s in spec.signals)
            print(f"{fr.timestamp:17.6f} {'Tx' if fr.tx else 'Rx'} {name:14s} {fields}")
        else:
            why = f"{fr.failure.kind}: {fr.failure.detail}" if fr.failure else "not decoded"
            print(f"{fr.timestamp:17.6f} {'Tx' if fr.tx else 'Rx'} {name:14s} BAD {why}")
    totals = rx.totals()
    bad = sum(totals.values())
    print(f"{n} frames, {n - bad} good, {bad} bad" + (": " + ", ".join(f"{k} {v}" for k, v in totals.items() if v)
                                                     if bad else ""))
    return 0


def run(args: argparse.Namespace) -> int:
    from hil.protocol.codec import get_codec
    from hil.protocol.errors import ProtocolError
    from hil.protocol.fit import config_problems
    from hil.settings.can import CanConfig
    from hil.settings.service import ServiceConfig

    cfg = None
    can_cfg = CanConfig()  # without --config: the `can:` and `service:` defaults
    rate = ServiceConfig().rate_hz
    source = "defaults"
    if args.config:
        from hil.config import load_config

        cfg = load_config(args.config)
        can_cfg = cfg.can
        rate = cfg.service.rate_hz
        source = args.config
    codec = get_codec(args.dbc or can_cfg.dbc or None)
    if args.decode:
        return _decode(codec, args.decode, can_cfg)
    from hil.protocol.dbc import find_dbc

    dbc_name = str(find_dbc(args.dbc or can_cfg.dbc or None))
    for line in _listing(codec, can_cfg, rate, dbc_name):
        print(line)
    if cfg is None:
        return 0
    problems = config_problems(cfg, codec)
    if problems:
        raise ProtocolError("; ".join(f"config {source}: {p}" for p in problems))
    tau = codec.spec("DriveCmd").signal("tau_m_cmd")
    w = codec.spec("MotorFb").signal("w_m")
    i = codec.spec("DriveCmd").signal("i_clutch_cmd")
    quantum = 2 * math.pi * rate / cfg.motor.encoder_cpr
    print(f"config {source} fits the DBC: torque resolution {tau.resolution:g} Nm = "
          f"{100 * tau.resolution / cfg.motor.torque_max:.3f} % of torque_max {cfg.motor.torque_max:g} Nm; speed "
          f"resolution {w.resolution:g} rad/s = 1/{quantum / w.resolution:.0f} of the encoder quantum "
          f"{quantum:.3g} rad/s; speed range +-{w.maximum:g} rad/s = {w.maximum / cfg.motor.speed_max:.2f} x speed_max; "
          f"current resolution {i.resolution:g} A = {100 * i.resolution / cfg.clutch.current_max:.2f} % of current_max")
    return 0
