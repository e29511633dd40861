"""The `drivers:` section of a config: how the virtual drivers and encoders behave (all keys optional).

    drivers:
      motor:
        protocol: native           # how the controller reaches the motor drive (docs/drives.md): native
                                   #   (drive.dbc's MotorFb / DriveCmd / StateRequest) | cia402 (CANopen CiA 402,
                                   #   its own keys in cia402: below, hil/settings/cia402.py) | odrive (ODrive
                                   #   CAN Simple, odrive: below, hil/settings/odrive.py; node_id 0..63)
        node_id: 1                 # the drive's node id on the bus (1..127; a native drive has none: unused)
        watchdog_timeout: 0.1      # s without a valid DriveCmd while ENABLED -> CMD_TIMEOUT (latched): the
                                   #   last line when the controller is silent (moteus' default; docs/safety.md);
                                   #   the controller's own limits sit inside it (service.watchdog)
        overspeed: 1.2             # trip OVERSPEED at this multiple of motor.speed_max (speed estimate)
        speed_limit_band: 0.05     # torque folds back linearly to 0 over the last 5 % below speed_max
                                   #   (only torque that drives the rotor faster; braking stays)
        overcurrent: 1.25          # trip OVERCURRENT at this multiple of torque_max / torque_constant
        e2e_errors: 5              # bad frames (CRC, counter, length, range) of DriveCmd/StateRequest ...
        e2e_window: 0.1            # ... within this many seconds -> E2E fault; cleared after a window
                                   #   without one
        speed_window: 1            # periods of the encoder count difference of the speed estimate
        speed_estimator: m_method  # the speed the drive reports: m_method (the count difference over
                                   #   speed_window periods) | pll (ODrive's tracking loop on the count,
                                   #   hil/model/encoder.py: kp = 2 bandwidth, ki = bandwidth^2)
        pll_bandwidth: 300.0       # rad/s, the PLL's; its speed lags about 2 / bandwidth (6.7 ms); stable
                                   #   while 2 bandwidth / service.rate_hz < 1 (the drives sample the encoders
                                   #   once a control period here)
        cia402:                    # protocol cia402 only (hil/settings/cia402.py documents each key)
          master_node_id: 127
          heartbeat_period: 0.004
          abort_connection: fault
          sync_cob_id: 0x80
          velocity_unit: 1.0471975511965976e-4
          sdo_timeout: 0.5
          start_timeout: 5.0
          eds: ""
          rated_torque: 0.0
        odrive:                    # protocol odrive only (hil/settings/odrive.py documents each key)
          heartbeat_rate: 0.01
          torques_rate: 0.01
      clutch:
        watchdog_timeout: 0.1      # s without a valid DriveCmd while ENABLED -> CMD_TIMEOUT (latched), then
                                   #   safe_reaction
        safe_reaction: release     # on a fault: release (current 0) | hold (keep the present current);
                                   #   default: clutch.safe_state
        overcurrent: 1.1           # trip OVERCURRENT above this multiple of clutch.current_max
        open_coil_time: 0.02       # s of measured current below open_coil_fraction of the setpoint ...
        open_coil_fraction: 0.1
        open_coil_min: 0.05        # ... for setpoints of at least this many A -> OPEN_COIL
        e2e_errors: 5
        e2e_window: 0.1
        thermal:                   # first-order coil heating, dT/dt = (rise (i/i_max)^2 - (T - ambient)) / tau
          time_constant: 300.0     # s
          rise_rated: 80.0         # K above ambient with current_max held
          ambient: 25.0            # deg C
          limit: 130.0             # deg C -> OVERTEMP (insulation class B)
          hysteresis: 10.0         # K: the cause is gone below limit - hysteresis
      encoder:
        cpr: 0                     # counts per revolution of the w_f and w_o encoders; 0 = motor.encoder_cpr
        speed_window: 1            # periods of the count difference
        speed_estimator: m_method  # m_method | pll, as drivers.motor's
        pll_bandwidth: 300.0       # rad/s
      lockstep:
        command_timeout: 1.0       # wall s a cross-process lockstep run waits for the controller's
                                   #   DriveCmd after a Sync before stepping without it (0 = forever)
      speeds:                      # where the Feedback's three speeds come from
        w_m: motor                 # the motor drive's own encoder (MotorFb, or the profile's feedback)
        w_f: encoder               # encoder (the encoder node's EncoderFb) | encoder_drive (the speed of the
        w_o: encoder               #   drivers.encoder_drive, rad/s of this shaft, replaces the EncoderFb's;
                                   #   at most one of w_f, w_o: one encoder per drive)

``drivers.encoder_drive:`` is optional and absent by default (no encoder drive: the EncoderFb gives w_f and
w_o, no frame of one on the bus); present, exactly one of ``speeds.w_f`` / ``w_o`` names it (its keys'
defaults shown)::

    drivers:
      encoder_drive:               # optional: a second drive that only reads an encoder (an ODrive's other axis,
                                   #   a second CiA 402 drive) on the flywheel or output shaft, never enabled,
                                   #   never sent a torque (docs/drives.md, "An encoder drive"); absent: none
        protocol: odrive           # required, no default: odrive | cia402 (no native: the native encoder is
                                   #   the encoder node itself, speeds ... encoder)
        node_id: 3                 # required, no default: its node id (ODrive 0..63, CiA 402 1..127), unique
                                   #   on the bus; an ODrive axis takes all 32 ids of its node, none may be
                                   #   drive.dbc's (check-config: node 2 holds StateRequest, 0x040)
        odrive:                    # protocol odrive: hil/settings/odrive.py's keys, for this axis
          heartbeat_rate: 0.01     # s, as the motor axis' (shorter than service.watchdog.stale_timeout)
          torques_rate: 0.0        # s: must be 0 here (torques_msg_rate_ms = 0: an idle axis' torque is unused)
        cia402:                    # protocol cia402: hil/settings/cia402.py's keys, for this drive; used:
          sync_cob_id: 0x80        #   sync_cob_id (with a CiA 402 motor drive: the same, its SYNC serves both),
          velocity_unit: 1.0471975511965976e-4   # velocity_unit (rad/s per unit of 0x606C), sdo_timeout,
                                   #   start_timeout, eds; the heartbeat keys and rated_torque are the motor's
                                   #   only (the encoder drive's heartbeat consumer 0x1016:1 is switched off);
                                   #   its TPDO needs the controller's SYNC: can.timeouts.EncoderFb at least
                                   #   service.watchdog.lost_time + two periods (check-config)

The schema is here, in hil, and ``hil.config`` reads it with the rest of the file (``Config.drivers``,
typed, always present), although the virtual hardware (``firmware_sim``) is what plays these values:
the controller PC, where ``firmware_sim`` is absent, still validates the whole file (``hil
check-config``) and one file configures both sides; and the controller must know the drives' own
limits and estimators (its watchdogs sit inside their command timeouts, its speed estimate needs their
encoder resolution and speed window). ``firmware_sim`` imports this module, never the reverse.

Two defaults come from the physical sections, as rules of the reader: ``encoder.cpr`` 0 is
``motor.encoder_cpr`` and ``clutch.safe_reaction`` defaults to ``clutch.safe_state``; a loaded Config
has both resolved.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hil.schema import Section
from hil.settings.cia402 import Cia402Config, load_cia402
from hil.settings.odrive import ODriveConfig, load_odrive

SAFE_REACTIONS = ("release", "hold")
SPEED_ESTIMATORS = ("m_method", "pll")  # hil.model.encoder
# drivers.motor.protocol: "native" (drive.dbc) and every profile with a section of its own, by the key of that
# section (drivers.motor.<protocol>:) -> its loader; the controller's side of each is hil.protocol.profile's
# registry, the virtual drive firmware_sim.profiles'
PROFILE_SECTIONS = {"cia402": load_cia402, "odrive": load_odrive}
PROTOCOLS = ("native", *PROFILE_SECTIONS)
SPEED_SOURCES = {"w_m": ("motor",), "w_f": ("encoder", "encoder_drive"),
                 "w_o": ("encoder", "encoder_drive")}  # implemented sources per speed
ENCODER_DRIVE_PROTOCOLS = ("odrive", "cia402")  # drivers.encoder_drive.protocol (no native: that is the encoder node)
ODRIVE_ENCODER = ODriveConfig(torques_rate=0.0)  # an encoder axis' defaults: no Get_Torques


@dataclass(frozen=True)
class MotorDriverConfig:
    protocol: str = "native"
    node_id: int = 1
    watchdog_timeout: float = 0.1  # s
    overspeed: float = 1.2
    speed_limit_band: float = 0.05
    overcurrent: float = 1.25
    e2e_errors: int = 5
    e2e_window: float = 0.1
    speed_window: int = 1
    speed_estimator: str = "m_method"
    pll_bandwidth: float = 300.0
    cia402: Cia402Config = field(default_factory=Cia402Config)
    odrive: ODriveConfig = field(default_factory=ODriveConfig)


@dataclass(frozen=True)
class ThermalConfig:
    time_constant: float = 300.0
    rise_rated: float = 80.0
    ambient: float = 25.0
    limit: float = 130.0
    hysteresis: float = 10.0


@dataclass(frozen=True)
class ClutchDriverConfig:
    watchdog_timeout: float = 0.1  # s
    safe_reaction: str = ""  # "" = clutch.safe_state (resolved by the reader)
    overcurrent: float = 1.1
    open_coil_time: float = 0.02
    open_coil_fraction: float = 0.1
    open_coil_min: float = 0.05
    e2e_errors: int = 5
    e2e_window: float = 0.1
    thermal: ThermalConfig = field(default_factory=ThermalConfig)


@dataclass(frozen=True)
class EncoderConfig:
    cpr: int = 0  # 0 = motor.encoder_cpr (resolved by the reader)
    speed_window: int = 1
    speed_estimator: str = "m_method"
    pll_bandwidth: float = 300.0


@dataclass(frozen=True)
class LockstepConfig:
    command_timeout: float = 1.0


@dataclass(frozen=True)
class SpeedsConfig:
    w_m: str = "motor"
    w_f: str = "encoder"
    w_o: str = "encoder"


@dataclass(frozen=True)
class EncoderDriveConfig:
    """drivers.encoder_drive: a second drive read only for its encoder (``shaft``: the speed it gives)."""

    protocol: str = "odrive"  # (required in the section: no default there)
    node_id: int = 3
    shaft: str = ""  # "w_f" | "w_o": the speed that names it (drivers.speeds)
    cia402: Cia402Config = field(default_factory=Cia402Config)
    odrive: ODriveConfig = ODRIVE_ENCODER


@dataclass(frozen=True)
class DriversConfig:
    motor: MotorDriverConfig = field(default_factory=MotorDriverConfig)
    clutch: ClutchDriverConfig = field(default_factory=ClutchDriverConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    lockstep: LockstepConfig = field(default_factory=LockstepConfig)
    speeds: SpeedsConfig = field(default_factory=SpeedsConfig)
    encoder_drive: EncoderDriveConfig | None = None  # None: no encoder drive (the section absent)


def _estimator(sec: Section, d: MotorDriverConfig | EncoderConfig, period: float | None) -> dict:
    """speed_estimator and pll_bandwidth: positive and, for a PLL (with the control ``period``), stable:
    2 bandwidth period < 1."""
    kind = sec.choice("speed_estimator", SPEED_ESTIMATORS, d.speed_estimator)
    bw = sec.number("pll_bandwidth", d.pll_bandwidth, positive=True, hi=1e6)
    if kind == "pll" and period and bw == bw:
        sec.check(2.0 * bw * period < 1.0, "pll_bandwidth", sec.data.get("pll_bandwidth", bw),
                  f"unstable at the drives' sample rate: needs 2 bandwidth / service.rate_hz < 1 "
                  f"(at most {0.5 / period:g} rad/s here)")
    return {"speed_estimator": kind, "pll_bandwidth": bw}


def load_drivers(sec: Section, encoder_cpr: int, safe_state: str, period: float | None = None) -> DriversConfig:
    """Validate a `drivers:` section (problems recorded in ``sec.problems``); ``encoder_cpr`` and
    ``safe_state`` (motor.encoder_cpr, clutch.safe_state) resolve the two defaults that follow them;
    ``period`` (the control period, s): the drives' sample period, for the PLL's stability."""
    d = DriversConfig()
    m = sec.section("motor", required=False)
    md = d.motor
    protocol = m.choice("protocol", PROTOCOLS, md.protocol)
    # a profile's own section is read whatever the protocol (one file validates whole), used by its protocol
    sections = {name: load(m.section(name, required=False)) for name, load in PROFILE_SECTIONS.items()}
    motor = MotorDriverConfig(
        protocol=protocol,
        node_id=m.number("node_id", md.node_id, integer=True, lo=0 if protocol == "odrive" else 1,
                         hi=63 if protocol == "odrive" else 127),  # ODrive: 6 bits of the 11-bit id
        watchdog_timeout=m.number("watchdog_timeout", md.watchdog_timeout, positive=True, hi=60.0),
        overspeed=m.number("overspeed", md.overspeed, lo=1.0, lo_open=True, hi=10.0),
        speed_limit_band=m.number("speed_limit_band", md.speed_limit_band, positive=True, hi=1.0),
        overcurrent=m.number("overcurrent", md.overcurrent, positive=True, hi=100.0),
        e2e_errors=m.number("e2e_errors", md.e2e_errors, integer=True, positive=True, hi=100000),
        e2e_window=m.number("e2e_window", md.e2e_window, positive=True, hi=3600.0),
        speed_window=m.number("speed_window", md.speed_window, integer=True, positive=True, hi=1000),
        **_estimator(m, md, period),
        **sections,
    )
    m.finish()
    c = sec.section("clutch", required=False)
    cd = d.clutch
    th = c.section("thermal", required=False)
    td = cd.thermal
    thermal = ThermalConfig(
        time_constant=th.number("time_constant", td.time_constant, positive=True),
        rise_rated=th.number("rise_rated", td.rise_rated, nonneg=True),
        ambient=th.number("ambient", td.ambient, lo=-60.0, hi=200.0),
        limit=th.number("limit", td.limit, lo=-60.0, hi=400.0),
        hysteresis=th.number("hysteresis", td.hysteresis, nonneg=True, hi=200.0),
    )
    th.check(thermal.limit > thermal.ambient, "limit", th.data.get("limit", thermal.limit),
             f"must be above drivers.clutch.thermal.ambient ({thermal.ambient:g})")
    th.finish()
    clutch = ClutchDriverConfig(
        watchdog_timeout=c.number("watchdog_timeout", cd.watchdog_timeout, positive=True, hi=60.0),
        safe_reaction=c.choice("safe_reaction", SAFE_REACTIONS, cd.safe_reaction or safe_state),
        overcurrent=c.number("overcurrent", cd.overcurrent, lo=1.0, lo_open=True, hi=100.0),
        open_coil_time=c.number("open_coil_time", cd.open_coil_time, positive=True, hi=60.0),
        open_coil_fraction=c.number("open_coil_fraction", cd.open_coil_fraction, positive=True, hi=1.0),
        open_coil_min=c.number("open_coil_min", cd.open_coil_min, positive=True),
        e2e_errors=c.number("e2e_errors", cd.e2e_errors, integer=True, positive=True, hi=100000),
        e2e_window=c.number("e2e_window", cd.e2e_window, positive=True, hi=3600.0),
        thermal=thermal,
    )
    c.finish()
    e = sec.section("encoder", required=False)
    ed = d.encoder
    cpr = e.number("cpr", ed.cpr, integer=True, nonneg=True, hi=1 << 30)
    encoder = EncoderConfig(
        cpr=int(cpr) or encoder_cpr,
        speed_window=e.number("speed_window", ed.speed_window, integer=True, positive=True, hi=1000),
        **_estimator(e, ed, period),
    )
    e.finish()
    ls = sec.section("lockstep", required=False)
    lockstep = LockstepConfig(command_timeout=ls.number("command_timeout", d.lockstep.command_timeout, nonneg=True,
                                                        hi=3600.0))
    ls.finish()
    sp = sec.section("speeds", required=False)
    sd = d.speeds
    speeds = SpeedsConfig(**{k: sp.choice(k, SPEED_SOURCES[k], getattr(sd, k)) for k in SPEED_SOURCES})
    sp.finish()
    encoder_drive = _encoder_drive(sec, sp, speeds)
    sec.finish()
    return DriversConfig(motor, clutch, encoder, lockstep, speeds, encoder_drive)


def _encoder_drive(sec: Section, sp: Section, speeds: SpeedsConfig) -> EncoderDriveConfig | None:
    """drivers.encoder_drive (None when absent), and the speeds that name it: exactly one of w_f, w_o."""
    named = [k for k in ("w_f", "w_o") if getattr(speeds, k) == "encoder_drive"]
    if len(named) > 1:
        sp.check(False, "w_o", "encoder_drive", "w_f names it too: one encoder per drive (at most one of w_f, w_o)")
    if not sec.has("encoder_drive"):
        if named:
            sp.check(False, named[0], "encoder_drive", "no drivers.encoder_drive section (its protocol and node_id)")
        return None
    e = sec.section("encoder_drive")
    protocol = e.choice("protocol", ENCODER_DRIVE_PROTOCOLS)
    odrive = protocol == "odrive"
    node_id = e.number("node_id", integer=True, lo=0 if odrive else 1, hi=63 if odrive else 127)
    out = EncoderDriveConfig(protocol=protocol, node_id=node_id, shaft=named[0] if named else "",
                             cia402=load_cia402(e.section("cia402", required=False)),
                             odrive=load_odrive(e.section("odrive", required=False), defaults=ODRIVE_ENCODER))
    if odrive and out.odrive.torques_rate == out.odrive.torques_rate:
        e.check(out.odrive.torques_rate == 0, "odrive.torques_rate", out.odrive.torques_rate,
                "must be 0 for an encoder drive (<axis>.config.can.torques_msg_rate_ms = 0: its torque is unused)")
    if not named:
        e.check(False, "protocol", protocol, "no speed names this drive (drivers.speeds.w_f or w_o: encoder_drive)")
    e.finish()
    return out
