"""The encoder drive (``drivers.encoder_drive``), the controller's side: a second drive read only for its encoder.

A lab's rig often has its flywheel or output encoder on a bought drive that drives nothing (an ODrive's second
axis, a second CiA 402 drive): ``drivers.speeds.w_f`` or ``w_o: encoder_drive`` takes that shaft's speed from it
instead of the encoder node's EncoderFb (docs/drives.md, "An encoder drive"). The drive is reached through the
motor profiles' own classes (``hil.protocol.odrive_profile``, ``hil.protocol.cia402``) in an encoder-only role,
the config seen as they read it (``drive_view``: the encoder drive as ``drivers.motor``):

    ed = make_encoder_drive(cfg, period)      # None without the section
    ed.open(io)                               # start (a ProfileIO): CiA 402's set-up by SDO / NMT; ODrive: none
    speed = ed.take(msg)                      # a frame of ed.rx_ids -> DriveSpeed (rad/s of its shaft) or None
    frames = ed.write(cycle)                  # the cycle's frames: a CiA 402 SYNC when no CiA 402 motor drive sends it
    EncoderDrive.frames(cfg), node_ids(cfg), problems(cfg), rx_ids_for(cfg)     # check-config, without a bus

The role never enables the drive nor commands a torque:

- ODrive: the axis stays IDLE; the service sends it nothing and hears its Heartbeat and Get_Encoder_Estimates
  (Vel_Estimate turns/s x 2 pi). A speed is used only with a heartbeat younger than stale_timeout (the motor
  axis' rule). The axis must not need the controller: ``<axis>.config.enable_watchdog = False`` (a
  WATCHDOG_TIMER_EXPIRED of an idle axis that reads an encoder is no fault and is not one here); any other axis
  error, or the axis armed (CLOSED_LOOP_CONTROL: not the service's doing), is the drive's fault;
- CiA 402: at start NMT pre-operational, 0x1000 profile 402, 0x1005 COB-ID SYNC, every RPDO disabled (the drive
  takes no controlword, no torque), TPDO1 = statusword 0x6041 + velocity actual value 0x606C, synchronous (6
  bytes: the motor drive's layout without the torque, which is not read), the heartbeat consumer 0x1016:1 off
  (the drive is never enabled: nothing to stop when the controller goes silent; with an ODrive or native motor
  no controller heartbeat runs at all), NMT operational; no 0x6060 mode. Every cycle the SYNC: the CiA 402 motor drive's
  when there is one on the same COB-ID (one SYNC serves both nodes), else this role's. A statusword in Fault, an
  EMCY error code or a boot-up while running (the mapping gone: ``lost``, set up again by the operator's reset)
  is the drive's fault.

The drive's speed replaces the EncoderFb's w_f or w_o (``SpeedJoin``, wired into the service by
``hil.service.speeds``); its fault is the encoder node's FAULT status (DRIVER_FAULT), its silence the EncoderFb's
staleness (STALE_FEEDBACK), the same limits. The operator's tools (`hil monitor`, `hil report` and `hil identify
--can-log` of a CAN log) hear it through ``EncoderListener``: the role as a listener (``EncoderDrive.listener``,
its profile's own ``listen``) and the same SpeedJoin, so they show and record the EncoderFb the service controls on.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any, Callable, NamedTuple, Sequence

import can

from hil.errors import ConfigError
from hil.protocol.messages import EncoderFb, EncoderStatus
from hil.protocol.profile import FrameUse, ProfileIO

log = logging.getLogger("hil.service")
KEY = "drivers.encoder_drive"
_FAULT = EncoderStatus.FAULT


class DriveSpeed(NamedTuple):
    """The encoder drive's news: its shaft's speed (rad/s) and why it is not usable ("" when it is)."""

    w: float
    fault: str


def drive_view(cfg: Any) -> Any:
    """``cfg`` with the encoder drive as ``drivers.motor`` (its protocol, node id and own subsections): what the
    profile classes and the virtual drives read."""
    ed = cfg.drivers.encoder_drive
    motor = dataclasses.replace(cfg.drivers.motor, protocol=ed.protocol, node_id=ed.node_id, cia402=ed.cia402,
                                odrive=ed.odrive)
    return dataclasses.replace(cfg, drivers=dataclasses.replace(cfg.drivers, motor=motor))


def _renamed(lines: Sequence[str]) -> list[str]:
    return [ln.replace("drivers.motor.", KEY + ".") for ln in lines]


class EncoderDrive:
    """The encoder-only role of one drive (the module's docstring); ``profile``: the motor profile class' object
    that decodes its frames."""

    protocol = ""

    def __init__(self, cfg: Any, period: float):
        problems = self.problems(cfg)
        if problems:
            raise ConfigError(problems)
        ed = cfg.drivers.encoder_drive
        self.node_id, self.shaft = ed.node_id, ed.shaft
        self.view = drive_view(cfg)
        self.profile = self._profile_class()(self.view, period)
        self.rx_ids: frozenset[int] = self.profile.rx_ids
        self.ignored = self.profile.ignored
        self.first: DriveSpeed | None = None
        self._fault = ""  # the latest fault logged (one line per change)
        self.quiet = False  # a listener's (the tools'): no log line of its own

    @classmethod
    def listener(cls, cfg: Any, period: float) -> "EncoderDrive":
        """The role as a listener (`hil monitor`, `hil report` / `hil identify --can-log` of a CAN log): its profile's
        own listener (``MotorProfile.listen``), ``take`` only, never ``open`` / ``write``, no log line."""
        d = cls(cfg, period)
        d.profile.listen()
        d.rx_ids = d.profile.rx_ids
        d.quiet = True
        return d

    @property
    def fault(self) -> str:
        """Why its latest speed is not used ("": it is), as ``take`` last said."""
        return self._fault

    def state_name(self) -> str:
        """The drive's own state as its protocol names it ("" before a frame told it)."""
        return ""

    @staticmethod
    def _profile_class() -> type:
        raise NotImplementedError

    @property
    def lost(self) -> str:
        return self.profile.lost

    def open(self, io: ProfileIO) -> None:
        """The start's set-up (blocking, bounded; a HilError names the drive's answer)."""

    def setup_again(self, io: ProfileIO) -> None:
        self.profile.setup_again(io)

    def take(self, msg: can.Message) -> DriveSpeed | None:
        fb = self.profile.take(msg)
        if fb is None:
            return None
        fault = self.fault_of(fb)
        if fault != self._fault and self.quiet:
            self._fault = fault
        elif fault != self._fault:
            self._fault = fault
            if fault:
                log.warning("encoder drive (%s node %d, %s): %s: its speed is not used", self.protocol,
                            self.node_id, self.shaft, fault)
            else:
                log.info("encoder drive (%s node %d, %s): good again", self.protocol, self.node_id, self.shaft)
        return DriveSpeed(fb.w_m, fault)

    def fault_of(self, fb: Any) -> str:
        raise NotImplementedError

    def write(self, cycle: int) -> Sequence[can.Message]:
        return ()

    def describe(self) -> str:
        return f"{self.profile.describe()}, encoder only, {self.shaft}"

    # --- check-config (no bus) -----------------------------------------------------------------------
    @classmethod
    def frames(cls, cfg: Any) -> list[FrameUse]:
        raise NotImplementedError

    @classmethod
    def rx_ids_for(cls, cfg: Any) -> frozenset[int]:
        return cls._profile_class().rx_ids_for(drive_view(cfg))

    @classmethod
    def node_ids(cls, cfg: Any) -> list[tuple[str, int]]:
        return [(KEY + ".node_id", cfg.drivers.encoder_drive.node_id)]

    @classmethod
    def problems(cls, cfg: Any) -> list[str]:
        return []


class ODriveEncoder(EncoderDrive):
    """An ODrive axis left IDLE whose encoder is read (Heartbeat, Get_Encoder_Estimates)."""

    protocol = "odrive"

    @staticmethod
    def _profile_class() -> type:
        from hil.protocol.odrive_profile import ODriveProfile

        return ODriveProfile

    def fault_of(self, fb: Any) -> str:
        from hil.protocol.odrive import AxisError, AxisState, error_names

        p = self.profile
        err = p.axis_error & ~int(AxisError.WATCHDOG_TIMER_EXPIRED)  # an idle axis' watchdog: no fault here
        if err:
            return f"axis error 0x{err:X} ({error_names(err)})"
        if p.axis_state == AxisState.CLOSED_LOOP_CONTROL:
            return "axis armed (CLOSED_LOOP_CONTROL): an encoder drive must stay IDLE"
        return ""

    def write(self, cycle: int) -> Sequence[can.Message]:
        self.profile.tick(cycle)  # the heartbeat's age; nothing is sent to the axis
        return ()

    def state_name(self) -> str:
        from hil.protocol.odrive import state_name

        st = self.profile.axis_state
        return "" if st is None else state_name(st)

    @classmethod
    def frames(cls, cfg: Any) -> list[FrameUse]:
        """The axis' own cyclic frames only: the service sends it none."""
        return [f for f in cls._profile_class().frames(drive_view(cfg)) if f.sender != "Controller"]

    @classmethod
    def problems(cls, cfg: Any) -> list[str]:
        return _renamed(cls._profile_class().problems(drive_view(cfg)))


class Cia402Encoder(EncoderDrive):
    """A CiA 402 drive left switched on disabled, NMT operational, its TPDO1 sent on the SYNC."""

    protocol = "cia402"

    def __init__(self, cfg: Any, period: float):
        super().__init__(cfg, period)
        m = cfg.drivers.motor
        # one SYNC serves both nodes when the motor drive is CiA 402 on the same COB-ID; else this role sends it
        self.own_sync = not (m.protocol == "cia402" and m.cia402.sync_cob_id == cfg.drivers.encoder_drive.cia402.sync_cob_id)
        self._sync = (can.Message(arbitration_id=cfg.drivers.encoder_drive.cia402.sync_cob_id, data=b"",
                                  is_extended_id=False),)

    @staticmethod
    def _profile_class() -> type:
        return _cia402_encoder_profile()

    def open(self, io: ProfileIO) -> None:
        self.profile.open(io)
        fb = self.profile.first_feedback
        self.first = None if fb is None else DriveSpeed(fb.w_m, self.fault_of(fb))

    def setup_again(self, io: ProfileIO) -> None:
        self.profile.setup_again(io)
        fb = self.profile.first_feedback
        self.first = None if fb is None else DriveSpeed(fb.w_m, self.fault_of(fb))

    def fault_of(self, fb: Any) -> str:
        from hil.protocol.cia402 import STATE_NAMES
        from hil.protocol.messages import DriverState

        p = self.profile
        if p.lost:
            return f"restarted ({p.lost}): set up again by a reset"
        if fb.motor_state == DriverState.FAULT:
            return f"{STATE_NAMES[p.state]}, error code 0x{p.error_code:04X}"
        if fb.motor_state == DriverState.ENABLED:
            return "OPERATION ENABLED: an encoder drive must stay disabled"
        return ""

    def write(self, cycle: int) -> Sequence[can.Message]:
        return self._sync if self.own_sync else ()

    def state_name(self) -> str:
        from hil.protocol.cia402 import STATE_NAMES

        p = self.profile
        return "" if p.last_fb is None and not p.lost else STATE_NAMES[p.state]

    @classmethod
    def problems(cls, cfg: Any) -> list[str]:
        """Its TPDO needs the controller's SYNC: a stall of the controller that service.watchdog.lost_time rides
        through is a gap in its speeds as long as itself + the SYNC -> TPDO latency, so the EncoderFb's staleness
        limit (can.timeouts.EncoderFb, else stale_timeout) must be at least lost_time + two periods, as
        configs/paper-viscous-cia402.yaml's MotorFb's is."""
        wd, period = cfg.service.watchdog, cfg.service.period
        limit = dict(cfg.can.timeouts).get("EncoderFb", wd.stale_timeout)
        need = wd.lost_time + 2 * period
        if limit >= need - 1e-9:
            return []
        return [f"can.timeouts.EncoderFb = {limit:g}: with a CiA 402 encoder drive (its TPDO on the controller's SYNC) "
                f"at least service.watchdog.lost_time + two periods = {need:g} s (a stall the service rides through "
                "would make the speed stale)"]

    @classmethod
    def frames(cls, cfg: Any) -> list[FrameUse]:
        from hil.protocol.cia402 import cob_ids

        view = drive_view(cfg)
        ids, n, rate = cob_ids(view), cfg.drivers.encoder_drive.node_id, cfg.service.rate_hz
        out = [FrameUse(f"TPDO1 (node {n})", ids["TPDO1"], 6, rate, "CiA 402 encoder drive"),
               FrameUse(f"EMCY (node {n})", ids["EMCY"], 8, 0.0, "CiA 402 encoder drive"),
               FrameUse(f"heartbeat (node {n})", ids["heartbeat"], 1, 0.0, "CiA 402 encoder drive"),
               FrameUse(f"SDO (node {n})", ids["SDO tx"], 8, 0.0, "CiA 402 encoder drive"),
               FrameUse(f"SDO (node {n}) request", ids["SDO rx"], 8, 0.0, "Controller")]
        m = cfg.drivers.motor
        if not (m.protocol == "cia402" and m.cia402.sync_cob_id == view.drivers.motor.cia402.sync_cob_id):
            out.append(FrameUse("CANopen SYNC (encoder drive)", ids["SYNC"], 0, rate, "Controller"))
        return out


_ENCODER_PROFILE: list[type] = []
TPDO1 = (0x6041, 0x606C)  # statusword, velocity actual value


class _NoTorque:
    """TPDO1 without 0x6077 as the motor profile's ``take`` reads its layout: (statusword, velocity, 0), the 0 by a
    torque unit of nan (the torque is not read)."""

    def __init__(self, layout: Any):
        self.size = layout.size
        self._unpack = layout.unpack

    def unpack(self, data: bytes) -> tuple[int, int, int]:
        sw, vel = self._unpack(data)
        return sw, vel, 0


def _cia402_encoder_profile() -> type:
    """Cia402Profile in the encoder role: its start's set-up (``_configure``) maps no RPDO, sets no mode and
    switches the heartbeat consumer off (the module's docstring); everything else is the motor drive's."""
    if _ENCODER_PROFILE:
        return _ENCODER_PROFILE[0]
    from hil.protocol.cia402 import Cia402Profile

    class Cia402EncoderProfile(Cia402Profile):
        drive_name = "CiA 402 encoder drive"
        section = KEY

        def _configure(self, sdo: Any, od: Any, io: ProfileIO, deadline: float) -> str:
            c = self.c
            self.step = "0x1005 COB-ID SYNC"
            if sdo[0x1005].raw & 0x7FF != c.sync_cob_id:
                sdo[0x1005].raw = c.sync_cob_id
            self.step = "RPDO disabled"
            maps = self.node.rpdo
            maps.read()
            for m in maps.map.values():
                m.enabled = False
            maps.save()
            self.step = "TPDO1 mapping"
            self._map(self.node.tpdo, TPDO1, "TPDO1")
            self._tpdo = _NoTorque(self._tpdo)
            self.tq_unit = float("nan")  # its torque is not read
            self.step = "0x1016 consumer heartbeat time"
            sdo[0x1016][1].raw = 0  # off: never enabled, nothing to stop
            return (f"encoder only: every RPDO disabled, TPDO1 0x{self.tpdo_id:03x} on SYNC 0x{c.sync_cob_id:03x}, "
                    "heartbeat consumer off")

        def listen(self) -> None:
            """The motor drive's listener, TPDO1 decoded by the encoder-only layout (0x6041 + 0x606C)."""
            import struct

            from hil.protocol.cia402 import _layout

            super().listen()
            self._tpdo = _NoTorque(struct.Struct(_layout(self.node.object_dictionary, TPDO1)))
            self.tq_unit = float("nan")

        def write(self, cycle: int, request: Any, mode: Any, tau_m: float) -> Sequence[can.Message]:
            raise AssertionError("an encoder drive is never written to")

        def final(self) -> Sequence[can.Message]:
            return ()

        def describe(self) -> str:
            return f"CiA 402 node {self.node_id} (TPDO1 on SYNC 0x{self.c.sync_cob_id:03x})"

    _ENCODER_PROFILE.append(Cia402EncoderProfile)
    return Cia402EncoderProfile


ROLES: dict[str, type[EncoderDrive]] = {"odrive": ODriveEncoder, "cia402": Cia402Encoder}


def encoder_drive_class(cfg: Any) -> type[EncoderDrive] | None:
    """The role's class of ``cfg``'s encoder drive (None: no drivers.encoder_drive)."""
    ed = cfg.drivers.encoder_drive
    return None if ed is None else ROLES[ed.protocol]


def make_encoder_drive(cfg: Any, period: float) -> EncoderDrive | None:
    """The encoder drive of ``cfg`` (None without the section)."""
    cls = encoder_drive_class(cfg)
    return None if cls is None else cls(cfg, period)


class SpeedJoin:
    """The encoder node's EncoderFb with ``shaft`` (w_f | w_o) from the encoder drive, to ``deliver``: the service's
    join (``hil.service.speeds``, whose docstring says the rules) and the operator tools' (``EncoderListener``)."""

    def __init__(self, shaft: str, deliver: Callable[[EncoderFb], Any]):
        if shaft not in ("w_f", "w_o"):
            raise ValueError(f"shaft {shaft!r}: w_f or w_o")
        self.flywheel = shaft == "w_f"
        self.deliver = deliver
        self._fb: EncoderFb | None = None
        self._speed: DriveSpeed | None = None
        self.joined = 0  # EncoderFb handed on

    def encoder(self, fb: EncoderFb) -> None:
        """The encoder node's EncoderFb."""
        self._fb = fb
        if self._speed is not None:
            self._join()

    def speed(self, s: DriveSpeed) -> None:
        """The encoder drive's speed."""
        self._speed = s
        if self._fb is not None:
            self._join()

    def _join(self) -> None:
        fb, s = self._fb, self._speed
        self._fb = self._speed = None
        status = _FAULT if s.fault else fb.encoder_status
        self.joined += 1
        if self.flywheel:
            self.deliver(EncoderFb(status, s.w, fb.w_o))
        else:
            self.deliver(EncoderFb(status, fb.w_f, s.w))

    def routes(self) -> dict[type, Callable[[Any], None]]:
        """The link's routes of the two (EncoderFb, DriveSpeed)."""
        return {EncoderFb: self.encoder, DriveSpeed: self.speed}


class EncoderListener:
    """The encoder drive as the operator's tools hear it (`hil monitor`, `hil report` and `hil identify --can-log`
    of a CAN log): the role's decoder as a listener (``EncoderDrive.listener``: it never sends) and the service's
    own ``SpeedJoin``, so each EncoderFb it hands on is the one the service's monitor gets from the same frames::

        lis = encoder_listener(cfg, dbc_ids=set(codec.by_id))   # None without drivers.encoder_drive
        if lis.owns(msg):
            lis.take(msg)                       # a frame of the drive's ids: its speed into the join
        lis.encoder(fb)                         # the encoder node's EncoderFb (drive.dbc, E2E-checked)
        for fb in lis.drain(): ...              # the joined EncoderFb since the last drain (or ``deliver``'s)

    ``ids``: every id of the drive's that is no drive.dbc frame (its rx_ids, and the frames it does not take:
    a CiA 402 SYNC, SDO requests), neither bad nor unknown to a listener."""

    def __init__(self, cfg: Any, deliver: Any = None, dbc_ids: Any = ()):
        cls = encoder_drive_class(cfg)
        self.drive = cls.listener(cfg, 1.0 / cfg.service.rate_hz)
        self._out: list[EncoderFb] = []
        self.join = SpeedJoin(self.drive.shaft, deliver if deliver is not None else self._out.append)
        self.rx_ids = self.drive.rx_ids
        self.ids = self.rx_ids | (frozenset(f.frame_id for f in cls.frames(cfg)) - frozenset(dbc_ids))
        self.speed: DriveSpeed | None = None  # the latest
        self.stamp = float("nan")  # its frame's timestamp (s)
        self.speeds = 0

    def owns(self, msg: can.Message) -> bool:
        return msg.arbitration_id in self.ids and not msg.is_extended_id and not msg.is_error_frame

    def take(self, msg: can.Message) -> DriveSpeed | None:
        """A frame of ``ids``: the drive's speed, if it carries one (joined)."""
        if msg.arbitration_id not in self.rx_ids:
            return None
        s = self.drive.take(msg)
        if s is not None:
            self.speed, self.stamp = s, msg.timestamp
            self.speeds += 1
            self.join.speed(s)
        return s

    def encoder(self, fb: EncoderFb) -> None:
        """The encoder node's EncoderFb."""
        self.join.encoder(fb)

    def drain(self) -> list[EncoderFb]:
        out, self._out[:] = list(self._out), []
        return out


def encoder_listener(cfg: Any, deliver: Any = None, dbc_ids: Any = ()) -> EncoderListener | None:
    """The tools' EncoderListener of ``cfg`` (None without drivers.encoder_drive)."""
    return None if cfg is None or cfg.drivers.encoder_drive is None else EncoderListener(cfg, deliver, dbc_ids)
