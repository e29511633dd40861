"""The `drivers:` section of a config: how the virtual drivers and encoders behave (all keys optional).

    drivers:
      motor:
        watchdog_timeout: 0.02     # s without a valid DriveCmd while ENABLED -> CMD_TIMEOUT (latched)
        overspeed: 1.2             # trip OVERSPEED at this multiple of motor.speed_max (speed estimate)
        speed_limit_band: 0.05     # torque folds back linearly to 0 over the last 5 % below speed_max
                                   #   (only torque that drives the rotor faster; braking stays)
        overcurrent: 1.25          # trip OVERCURRENT at this multiple of torque_max / torque_constant
        e2e_errors: 5              # bad frames (CRC, counter, length, range) of DriveCmd/StateRequest ...
        e2e_window: 0.1            # ... within this many seconds -> E2E fault; cleared after a window
                                   #   without one
        speed_window: 1            # periods of the encoder count difference of the speed estimate
      clutch:
        watchdog_timeout: 0.05     # s without a valid DriveCmd while ENABLED -> CMD_TIMEOUT (latched)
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
      lockstep:
        command_timeout: 1.0       # wall s a cross-process lockstep run waits for the controller's
                                   #   DriveCmd after a Sync before stepping without it (0 = forever)

`hil.config` owns the config loader and never imports this package: it passes the raw `drivers:`
mapping through (``Config.drivers``) and ``drivers_of(cfg)`` validates it here. ``load(path)`` does both
and reports the problems of the physical sections and of `drivers:` together, one line each.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

from hil.config import Config, parse_config
from hil.errors import ConfigError
from hil.schema import Problems, Section, load_yaml
from hil.shipped import resolve


@dataclass(frozen=True)
class MotorDriverConfig:
    watchdog_timeout: float = 0.02
    overspeed: float = 1.2
    speed_limit_band: float = 0.05
    overcurrent: float = 1.25
    e2e_errors: int = 5
    e2e_window: float = 0.1
    speed_window: int = 1


@dataclass(frozen=True)
class ThermalConfig:
    time_constant: float = 300.0
    rise_rated: float = 80.0
    ambient: float = 25.0
    limit: float = 130.0
    hysteresis: float = 10.0


@dataclass(frozen=True)
class ClutchDriverConfig:
    watchdog_timeout: float = 0.05
    safe_reaction: str = "release"
    overcurrent: float = 1.1
    open_coil_time: float = 0.02
    open_coil_fraction: float = 0.1
    open_coil_min: float = 0.05
    e2e_errors: int = 5
    e2e_window: float = 0.1
    thermal: ThermalConfig = field(default_factory=ThermalConfig)


@dataclass(frozen=True)
class EncoderConfig:
    cpr: int = 4096  # resolved: never 0
    speed_window: int = 1


@dataclass(frozen=True)
class LockstepConfig:
    command_timeout: float = 1.0


@dataclass(frozen=True)
class DriversConfig:
    motor: MotorDriverConfig = field(default_factory=MotorDriverConfig)
    clutch: ClutchDriverConfig = field(default_factory=ClutchDriverConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    lockstep: LockstepConfig = field(default_factory=LockstepConfig)


def load_drivers(sec: Section, cfg: Config) -> DriversConfig:
    """Validate a `drivers:` section (problems recorded in ``sec.problems``); defaults need ``cfg``."""
    m = sec.section("motor", required=False)
    motor = MotorDriverConfig(
        watchdog_timeout=m.number("watchdog_timeout", 0.02, positive=True, hi=60.0),
        overspeed=m.number("overspeed", 1.2, lo=1.0, lo_open=True, hi=10.0),
        speed_limit_band=m.number("speed_limit_band", 0.05, positive=True, hi=1.0),
        overcurrent=m.number("overcurrent", 1.25, positive=True, hi=100.0),
        e2e_errors=m.number("e2e_errors", 5, integer=True, positive=True, hi=100000, fallback=5),
        e2e_window=m.number("e2e_window", 0.1, positive=True, hi=3600.0),
        speed_window=m.number("speed_window", 1, integer=True, positive=True, hi=1000, fallback=1),
    )
    m.finish()
    c = sec.section("clutch", required=False)
    th = c.section("thermal", required=False)
    thermal = ThermalConfig(
        time_constant=th.number("time_constant", 300.0, positive=True),
        rise_rated=th.number("rise_rated", 80.0, nonneg=True),
        ambient=th.number("ambient", 25.0, lo=-60.0, hi=200.0),
        limit=th.number("limit", 130.0, lo=-60.0, hi=400.0),
        hysteresis=th.number("hysteresis", 10.0, nonneg=True, hi=200.0),
    )
    th.check(thermal.limit > thermal.ambient, "limit", th.data.get("limit", thermal.limit),
             f"must be above drivers.clutch.thermal.ambient ({thermal.ambient:g})")
    th.finish()
    clutch = ClutchDriverConfig(
        watchdog_timeout=c.number("watchdog_timeout", 0.05, positive=True, hi=60.0),
        safe_reaction=c.choice("safe_reaction", ("release", "hold"), cfg.clutch.safe_state),
        overcurrent=c.number("overcurrent", 1.1, lo=1.0, lo_open=True, hi=100.0),
        open_coil_time=c.number("open_coil_time", 0.02, positive=True, hi=60.0),
        open_coil_fraction=c.number("open_coil_fraction", 0.1, positive=True, hi=1.0),
        open_coil_min=c.number("open_coil_min", 0.05, positive=True),
        e2e_errors=c.number("e2e_errors", 5, integer=True, positive=True, hi=100000, fallback=5),
        e2e_window=c.number("e2e_window", 0.1, positive=True, hi=3600.0),
        thermal=thermal,
    )
    c.finish()
    e = sec.section("encoder", required=False)
    cpr = e.number("cpr", 0, integer=True, nonneg=True, hi=1 << 30, fallback=0)
    encoder = EncoderConfig(
        cpr=int(cpr) or cfg.motor.encoder_cpr,
        speed_window=e.number("speed_window", 1, integer=True, positive=True, hi=1000, fallback=1),
    )
    e.finish()
    ls = sec.section("lockstep", required=False)
    lockstep = LockstepConfig(command_timeout=ls.number("command_timeout", 1.0, nonneg=True, hi=3600.0))
    ls.finish()
    sec.finish()
    return DriversConfig(motor, clutch, encoder, lockstep)


def parse_drivers(data: Any, cfg: Config, source: str = "") -> DriversConfig:
    """A DriversConfig from the raw `drivers:` mapping (None: all defaults); ConfigError naming the key."""
    problems = Problems(source)
    top = Section({"drivers": data} if data is not None else {}, "", problems)
    drivers = load_drivers(top.section("drivers", required=False), cfg)
    problems.raise_if_any()
    return drivers


def drivers_of(cfg: Config) -> DriversConfig:
    """The drivers settings of a Config (its raw ``drivers`` mapping, validated; absent: the defaults)."""
    return parse_drivers(getattr(cfg, "drivers", None), cfg, cfg.source)


def load(path: str) -> tuple[Config, DriversConfig]:
    """Load one config file: the Config (by hil.config) and its `drivers:` section (by this module).
    Problems of both are reported together, one line each. ``path``: a file or a shipped config's name."""
    path = resolve("config", path)
    data = load_yaml(path, "config file")
    raw = None
    if isinstance(data, dict) and "drivers" in data:
        data = copy.copy(data)
        raw = data.pop("drivers")
    cfg_error = None
    try:
        cfg = parse_config(data, source=str(path))
    except ConfigError as exc:
        cfg_error = exc
    if cfg_error is not None:
        lines = list(cfg_error.problems)
        if raw is not None:
            try:  # the drivers' own problems too, judged against a config with defaults where needed
                _check_only(raw, str(path))
            except ConfigError as exc:
                lines += exc.problems
        raise ConfigError(lines)
    if raw is None:
        raw = getattr(cfg, "drivers", None)
    return cfg, parse_drivers(raw, cfg, str(path))


def _check_only(raw: Any, source: str) -> None:
    """Validate a drivers section without a valid Config (for error reports only)."""

    class _Stub:
        class clutch:
            safe_state = "release"

        class motor:
            encoder_cpr = 4096

    parse_drivers(raw, _Stub, source)  # type: ignore[arg-type]


__all__ = [
    "ClutchDriverConfig",
    "DriversConfig",
    "EncoderConfig",
    "LockstepConfig",
    "MotorDriverConfig",
    "ThermalConfig",
    "drivers_of",
    "load",
    "load_drivers",
    "parse_drivers",
]
