"""The drive-profile seam, the controller's side: how the service reaches the motor drive on the bus.

The service speaks drive.dbc to every node (the clutch driver, the encoder node, its own heartbeat); the
motor drive is reached through the profile ``drivers.motor.protocol`` names. A profile turns the drive's
frames into the service's motor feedback (one ``MotorFb``: the drive's state as a ``DriverState``, w_m,
tau_m, its fault as a ``MotorFault``) and the service's motor commands (the StateRequest's motor request:
DISABLE / READY / ENABLE / FAULT_RESET, the DriveCmd's motor mode and torque) into its frames. The monitor,
the safety policy, the estimator and the strategies see the same Feedback whatever the profile.

``native`` is drive.dbc itself (no profile object: the link's own MotorFb / DriveCmd path, unchanged).
Every other protocol is a ``MotorProfile`` subclass registered in ``PROFILES`` by its key; its config
section is ``drivers.motor.<protocol>`` (``hil.settings.drivers.PROFILE_SECTIONS``) and its virtual drive
is ``firmware_sim.profiles``'. The seam, as the link (``hil.service.link``) uses it::

    profile = make_profile(cfg, period)          # None for native
    profile.open(io)                             # start: the drive's set-up (blocking; SDO, NMT ...), at most
                                                 #   start_timeout; io.send(frame), io.pump(): frames in
    fb = profile.take(msg)                       # a frame whose id is in profile.rx_ids -> MotorFb or None
    frames = profile.write(cycle, request, mode, tau_m)   # the cycle's frames, sent before the DriveCmd
    frames = profile.final()                     # the last frames (torque off, the drive disabled)

and, for `hil check-config` without a bus (``hil.protocol.fit``), the class's ``frames(cfg)`` (every frame
it puts on the bus with its worst-case rate: the bus load), ``node_ids(cfg)`` (the node ids it
occupies: unique on the bus), ``frames`` ids also checked against drive.dbc's, and ``problems(cfg)`` (its own
rules, such as its last line's nesting with the service's limits).

A profile's own timing needs are its own: it is told the control period and each cycle's number; what it
sends per cycle (a SYNC, a heartbeat every so many cycles) it decides in ``write``. Frames it cannot use
(garbage, another node's, a wrong length) are ignored and counted in ``ignored`` (by reason), never raised.
The drive's own error code (CiA 402's 0x603F, ODrive's axis error) is ``error_code`` (0: none): the log
line of the fault and the telemetry's ``motor_error`` column.
"""

from __future__ import annotations

import importlib
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import can

from hil.errors import HilError

from hil.protocol.messages import DriverRequest, MotorFb, MotorMode

# drivers.motor.protocol -> "module:class" of its MotorProfile (imported when asked for)
PROFILES: dict[str, str] = {"cia402": "hil.protocol.cia402:Cia402Profile",
                             "odrive": "hil.protocol.odrive_profile:ODriveProfile"}


@dataclass(frozen=True)
class FrameUse:
    """One frame a profile puts on the bus (the bus load, the id collision check)."""

    name: str  # e.g. "RPDO1 (node 1)"
    frame_id: int
    length: int  # data bytes
    rate_hz: float  # worst case
    sender: str  # "Controller" or the drive's name


class ProfileIO:
    """What ``MotorProfile.open`` may use of the link: ``send`` a frame now; ``pump`` hands every waiting
    frame to ``on_frame`` (the profile's, during the start only) and, in one process (the bench), lets the
    other end run (``other``: the virtual hardware's poll)."""

    def __init__(self, send: Callable[[can.Message], bool], poll: Callable[[], Any],
                 other: Callable[[], Any] | None = None):
        self.send = send
        self._poll = poll
        self.other = other
        self.on_frame: Callable[[can.Message], None] = lambda msg: None
        self.others: list[Any] = []  # frames not the profile's that came meanwhile (dropped: the loop starts fresh)

    def pump(self) -> int:
        """Every frame waiting, to ``on_frame``; returns how many."""
        if self.other is not None:
            self.other()
        n = 0
        while True:
            msg = self._poll()
            if msg is None:
                return n
            n += 1
            if isinstance(msg, can.Message):
                self.on_frame(msg)


class MotorProfile:
    """A motor drive's protocol, seen from the controller (see the module's docstring)."""

    protocol = ""
    drive_name = "MotorDrive"

    def __init__(self, cfg: Any, period: float):
        self.cfg = cfg
        self.period = period
        self.node_id = cfg.drivers.motor.node_id
        self.rx_ids: frozenset[int] = frozenset()
        self.ignored: Counter[str] = Counter()  # frames ignored, by reason
        self.error_code = 0
        self.first_feedback: MotorFb | None = None  # a feedback the start already had (the first cycle's)
        self.lost = ""  # why the drive's set-up is gone (it restarted while running): "" while it holds
        # the service's latched fault (hil.service.state.Fault's value, 0: none), set by the link before each
        # write: a profile whose drive has a latched fault stop of its own (ODrive's Estop) tells it from a stop
        self.service_fault = 0

    @classmethod
    def listener(cls, cfg: Any, period: float) -> "MotorProfile":
        """A profile that only decodes the drive's frames (`hil monitor`, `hil report` of a CAN log): ``take``
        only, never ``open`` / ``write``."""
        p = cls(cfg, period)
        p.listen()
        return p

    def listen(self) -> None:
        """Make this profile a listener (``listener``): what the service's start would have learnt of the drive,
        from the config and the frames it hears."""

    def setup_again(self, io: ProfileIO) -> None:
        """A drive that restarted (``lost``): the start's set-up again, on the operator's reset (blocking, as
        ``open``; a HilError leaves it lost)."""
        self.lost = ""
        self.open(io)

    # --- the start ---------------------------------------------------------------------------------
    def open(self, io: ProfileIO) -> None:
        """Set the drive up (blocking, bounded by the profile's start timeout); a drive that does not answer
        or refuses is a HilError naming the object and the drive's answer."""

    # --- the cycle ---------------------------------------------------------------------------------
    def take(self, msg: can.Message) -> MotorFb | None:
        """One frame of ``rx_ids``: the drive's feedback (a MotorFb) when it carries one, else None."""
        raise NotImplementedError

    def write(self, cycle: int, request: DriverRequest, mode: MotorMode, tau_m: float) -> Sequence[can.Message]:
        """The frames of cycle ``cycle`` for the service's motor request, mode and torque (N m)."""
        raise NotImplementedError

    def final(self) -> Sequence[can.Message]:
        """The last frames: torque off and the drive told to disable."""
        raise NotImplementedError

    def describe(self) -> str:
        return f"{self.protocol} node {self.node_id}"

    # --- check-config (no bus) ---------------------------------------------------------------------
    @classmethod
    def frames(cls, cfg: Any) -> list[FrameUse]:
        """Every frame this profile puts on the bus for ``cfg``, at its worst-case rate."""
        raise NotImplementedError

    @classmethod
    def rx_ids_for(cls, cfg: Any) -> frozenset[int]:
        """The ids a profile of ``cfg`` takes (``rx_ids`` before it is built: a bus's receive filter)."""
        raise NotImplementedError

    @classmethod
    def node_ids(cls, cfg: Any) -> list[tuple[str, int]]:
        """(config key, node id) of every node id the profile occupies on the bus."""
        return [("drivers.motor.node_id", cfg.drivers.motor.node_id)]

    @classmethod
    def problems(cls, cfg: Any) -> list[str]:
        """The profile's own rules on ``cfg`` (one line each), e.g. how its last line nests with the service's
        limits (docs/safety.md)."""
        return []


_new_message = can.Message.__new__


def frame(arbitration_id: int, data: bytes) -> can.Message:
    """A standard-id data frame, as ``can.Message(arbitration_id=..., data=..., is_extended_id=False)`` builds it,
    in half its time (0.8 against 1.8 us here): every slot set, nothing checked (a profile's own frames, each
    cycle)."""
    m = _new_message(can.Message)
    m.timestamp = 0.0
    m.arbitration_id = arbitration_id
    m.is_extended_id = m.is_remote_frame = m.is_error_frame = m.is_fd = m.bitrate_switch = False
    m.error_state_indicator = False
    m.channel = None
    m.is_rx = True
    m.data = bytearray(data)
    m.dlc = len(data)
    return m


def registered(registry: dict[str, str], protocol: str, what: str) -> Any:
    """The class a registry ({protocol: "module:Class"}) names for ``protocol`` (None: native), imported only
    when asked for; an unknown protocol is one line naming the key (``what``: what the registry holds)."""
    if protocol == "native":
        return None
    where = registry.get(protocol)
    if where is None:
        raise HilError(f"drivers.motor.protocol {protocol!r}: no {what} (known: native, {', '.join(registry)})")
    mod, _, name = where.partition(":")
    return getattr(importlib.import_module(mod), name)


def profile_class(protocol: str) -> type[MotorProfile] | None:
    """The MotorProfile class of ``protocol`` (None: native)."""
    return registered(PROFILES, protocol, "profile")


def make_profile(cfg: Any, period: float) -> MotorProfile | None:
    """The motor drive's profile for ``cfg`` (None for the native drive.dbc drive)."""
    cls = profile_class(cfg.drivers.motor.protocol)
    return None if cls is None else cls(cfg, period)


def make_listener(cfg: Any) -> MotorProfile | None:
    """The motor drive's profile for ``cfg`` as a listener (None for the native drive: drive.dbc's MotorFb)."""
    cls = profile_class(cfg.drivers.motor.protocol)
    return None if cls is None else cls.listener(cfg, 1.0 / cfg.service.rate_hz)


Extra = Callable[[], Sequence[float]]


def error_columns(profile: MotorProfile | None, encoder_drive: Any, columns: Sequence[str],
                  extra: Extra | None) -> tuple[tuple[str, ...], Extra | None]:
    """A telemetry recorder's extra columns and their function with the drives' own error codes first:
    ``motor_error`` (the motor drive's profile's ``error_code``: 0x603F, an ODrive axis error) with a profile,
    ``encoder_drive_error`` (the encoder drive's, ``drivers.encoder_drive``) with one; as given with neither."""
    ed = encoder_drive.profile if encoder_drive is not None else None
    names = (("motor_error",) if profile is not None else ()) + (("encoder_drive_error",) if ed is not None else ())
    if not names:
        return tuple(columns), extra
    codes = [d for d in (profile, ed) if d is not None]
    a, b = codes[0], codes[-1]  # one call a cycle, no loop on the 1 kHz path
    own = (lambda: (float(a.error_code),)) if len(codes) == 1 else (lambda: (float(a.error_code), float(b.error_code)))
    return (*names, *columns), own if extra is None else (lambda: (*own(), *extra()))
