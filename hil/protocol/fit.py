"""Does a motor/clutch config fit the DBC? Ranges and resolutions against the config's limits.

The DBC is one contract for every motor/clutch pair, so its scales are fixed; this check tells when
a config (a bigger motor, a faster encoder, a higher control rate) needs a new DBC version:

- torque: torque_max within tau_m_cmd and tau_m, resolution <= 1 % of torque_max;
- speed: OVERSPEED_MARGIN x speed_max within w_m (an overspeed must still be measurable), resolution
  finer than the encoder's speed quantum at the control rate, 2 pi / (encoder_cpr x period);
- clutch: current_max within i_clutch_cmd and i_clutch, resolution <= 1 % of current_max;
- bus: worst-case load at the configured bitrate and control rate <= 50 %;
- names: every message the config names (``can.timeouts``) is one of the DBC's (``reference_problems``;
  the config reader, at the ground floor, does not read the DBC);
- a motor drive of another protocol (``drivers.motor.protocol``, ``hil.protocol.profile``): its frames'
  ids against drive.dbc's on the same bus (drive.dbc's MotorFb is then not sent; its Sync only in lockstep
  or with service.sync), the node ids it occupies unique, and the bus load of every frame on the bus against
  ``PROFILE_BUS_LOAD_LIMIT`` (70 %: cyclic synchronous traffic; ``profile_problems``);
- an encoder drive (``drivers.encoder_drive``, ``hil.protocol.encoder_drive``) likewise: its frames' ids, its
  node id unique beside the motor drive's, its frames in the bus load (with the native motor drive too), and
  for an ODrive axis, which takes every id of its node (node_id << 5 | 0..31) as a command of its own, none
  of them one of drive.dbc's.
"""

from __future__ import annotations

import math

from hil.config import Config
from hil.protocol.busload import BUS_LOAD_LIMIT, BusLoad, bus_load
from hil.protocol.busload import PROFILE_BUS_LOAD_LIMIT, frame_bits
from hil.protocol.codec import Codec
from hil.protocol.encoder_drive import encoder_drive_class
from hil.protocol.profile import profile_class
from hil.schema import Problems
from hil.settings.can import CanConfig

OVERSPEED_MARGIN = 1.2
RESOLUTION_FRACTION = 0.01


def reference_problems(can: CanConfig, source: str = "") -> list[str]:
    """One line per name in the `can:` section the DBC does not have (can.timeouts), or the DBC that does
    not load; as the config reader words a problem (``source: key = value: rule``)."""
    if not can.timeouts:
        return []
    from hil.protocol.dbc import load_database

    problems = Problems(source)
    try:
        names = {m.name for m in load_database(can.dbc or None).messages}
    except Exception as exc:  # the DBC itself is broken: one problem line
        problems.add("can.dbc", can.dbc or "(default)", str(exc))
        return problems.lines
    for name, seconds in can.timeouts:
        if name not in names:
            problems.add(f"can.timeouts.{name}", seconds, "not a message of the DBC: " + ", ".join(sorted(names)))
    return problems.lines


def config_problems(cfg: Config, codec: Codec, load: BusLoad | None = None) -> list[str]:
    """One line per way ``cfg`` does not fit the DBC (the names it uses, the ranges, the bus load); empty
    if it fits."""
    out: list[str] = reference_problems(cfg.can)
    rate = cfg.service.rate_hz
    motor, clutch = cfg.motor, cfg.clutch

    def within(key: str, value: float, frame: str, signal: str) -> None:
        sig = codec.spec(frame).signal(signal)
        if not sig.minimum <= value <= sig.maximum:
            out.append(f"{key} = {value:g}: outside {frame}.{signal} [{sig.minimum:g}, {sig.maximum:g}] {sig.unit}")

    def fine(key: str, value: float, frame: str, signal: str, limit: float, why: str) -> None:
        sig = codec.spec(frame).signal(signal)
        if not sig.resolution <= limit:
            out.append(f"{key} = {value:g}: {frame}.{signal} resolution {sig.resolution:g} {sig.unit} "
                       f"is coarser than {why} ({limit:g})")

    for frame, signal in (("DriveCmd", "tau_m_cmd"), ("MotorFb", "tau_m")):
        within("motor.torque_max", motor.torque_max, frame, signal)
        within("motor.torque_max", -motor.torque_max, frame, signal)
        fine("motor.torque_max", motor.torque_max, frame, signal, RESOLUTION_FRACTION * motor.torque_max,
             "1 % of torque_max")
    within("motor.speed_max", OVERSPEED_MARGIN * motor.speed_max, "MotorFb", "w_m")
    quantum = 2 * math.pi * rate / motor.encoder_cpr
    for frame, signal in (("MotorFb", "w_m"), ("EncoderFb", "w_f"), ("EncoderFb", "w_o")):
        fine("motor.encoder_cpr", motor.encoder_cpr, frame, signal, quantum,
             "the encoder's speed quantum at the control rate")
    for frame, signal in (("DriveCmd", "i_clutch_cmd"), ("ClutchFb", "i_clutch")):
        within("clutch.current_max", clutch.current_max, frame, signal)
        fine("clutch.current_max", clutch.current_max, frame, signal, RESOLUTION_FRACTION * clutch.current_max,
             "1 % of current_max")
    cls = profile_class(cfg.drivers.motor.protocol)
    if cls is not None or cfg.drivers.encoder_drive is not None:
        return out + profile_problems(cfg, codec, cls)
    load = load or bus_load(codec, cfg.can.bitrate, rate)
    if not load.ok:
        out.append(f"service.rate_hz = {rate:g}: worst-case bus load {100 * load.fraction:.1f} % of "
                   f"{load.bitrate / 1000:g} kbit/s exceeds {100 * BUS_LOAD_LIMIT:.0f} %")
    return out


def _native(cfg: Config, codec: Codec, cls: type | None) -> list:
    """drive.dbc's messages on the bus: without MotorFb beside a profile's motor drive, its Sync only where it
    runs (lockstep or service.sync)."""
    sync_on = cfg.service.clock == "lockstep" or cfg.service.sync
    return [s for s in codec.messages.values()
            if (cls is None or s.senders != ("MotorDriver",)) and (s.name != "Sync" or sync_on)]


def _frames(cfg: Config, cls: type | None) -> list:
    """The profile's frames and the encoder drive's (hil.protocol.profile.FrameUse)."""
    enc = encoder_drive_class(cfg)
    return (cls.frames(cfg) if cls is not None else []) + (enc.frames(cfg) if enc is not None else [])


def profile_bus_load(cfg: Config, codec: Codec, cls: type | None) -> float:
    """The worst-case bus load (fraction of can.bitrate) of every frame on a bus with the profile ``cls``'s motor
    drive (None: the native one) and the encoder drive, if any: drive.dbc's (``_native``), the drives' at their
    rates."""
    rate = cfg.service.rate_hz
    bits = sum(frame_bits(s.length) / (s.period(1.0 / rate) or math.inf) for s in _native(cfg, codec, cls))
    bits += sum(frame_bits(f.length) * f.rate_hz for f in _frames(cfg, cls))
    return bits / cfg.can.bitrate


def profile_problems(cfg: Config, codec: Codec, cls: type | None = None) -> list[str]:
    """A profile's checks (no bus): its frame ids against drive.dbc's ids on the bus, the node ids unique,
    the worst-case bus load of every frame on the bus (drive.dbc's without MotorFb, its Sync only where it
    runs: lockstep or service.sync; the profile's at their rates)."""
    cls = cls or profile_class(cfg.drivers.motor.protocol)
    enc = encoder_drive_class(cfg)
    if cls is None and enc is None:
        return []
    out: list[str] = []
    native = _native(cfg, codec, cls)
    ids = {s.frame_id: f"drive.dbc {s.name}" for s in native}
    drives = [(f"drivers.motor.protocol = {cfg.drivers.motor.protocol}", c) for c in (cls,) if c is not None]
    drives += [(f"drivers.encoder_drive.protocol = {cfg.drivers.encoder_drive.protocol}", e) for e in (enc,) if e]
    for key, drive in drives:
        for f in drive.frames(cfg):
            if f.frame_id in ids and ids[f.frame_id] != f.name:
                out.append(f"{key}: {f.name} id 0x{f.frame_id:03x} collides with {ids[f.frame_id]} on the same bus")
            ids.setdefault(f.frame_id, f.name)
    out += (cls.problems(cfg) if cls is not None else []) + (enc.problems(cfg) if enc is not None else [])
    if enc is not None and cfg.drivers.encoder_drive.protocol == "odrive":
        node = cfg.drivers.encoder_drive.node_id
        for s in native:
            if s.frame_id >> 5 == node:  # the axis' own id range (hil.protocol.odrive: node_id << 5 | cmd_id)
                out.append(f"drivers.encoder_drive.node_id = {node}: drive.dbc's {s.name} (0x{s.frame_id:03x}) is in "
                           f"this ODrive axis' ids 0x{node << 5:03x}..0x{node << 5 | 31:03x} (the axis would take it "
                           f"as its own command 0x{s.frame_id & 31:02x}): choose another node id")
    seen: dict[int, str] = {}
    node_ids = (cls.node_ids(cfg) if cls is not None else []) + (enc.node_ids(cfg) if enc is not None else [])
    for k, n in node_ids:
        if n in seen:
            out.append(f"{k} = {n}: node id already taken by {seen[n]} (node ids must be unique on the bus)")
        seen.setdefault(n, k)
    rate = cfg.service.rate_hz
    frac = profile_bus_load(cfg, codec, cls)
    if frac > PROFILE_BUS_LOAD_LIMIT:
        lim = 100 * PROFILE_BUS_LOAD_LIMIT
        what = " and the encoder drive's" if enc is not None else ""
        out.append(f"service.rate_hz = {rate:g}: worst-case bus load {100 * frac:.1f} % of {cfg.can.bitrate / 1000:g} "
                   f"kbit/s with the {cfg.drivers.motor.protocol} drive's frames{what} exceeds {lim:.0f} % "
                   "(hil.protocol.busload.PROFILE_BUS_LOAD_LIMIT)")
    return out
