"""Where the Feedback's speeds come from (``drivers.speeds``): the encoder drive's speed into the EncoderFb.

With ``drivers.speeds.w_f`` or ``w_o: encoder_drive`` (``hil.protocol.encoder_drive``) that shaft's speed is
the encoder drive's, the other one the encoder node's. ``SpeedJoin`` sits on the EncoderFb's route (the link
hands it the encoder node's EncoderFb and the drive's ``DriveSpeed``) and hands the monitor one EncoderFb
per pair: the latest of each, once both came since the last one handed on. So the monitor, the estimator,
the fault policy and the strategies see the EncoderFb they always did, and:

- either source silent -> no EncoderFb -> stale after ``watchdog.stale_timeout``: STALE_FEEDBACK, torque 0
  within the staleness limit + one cycle (the encoder node's own rule and numbers, not a copy of them);
- the drive reporting a fault (``DriveSpeed.fault``) -> the EncoderFb's status FAULT: the monitor's
  "Encoder FAULT", DRIVER_FAULT (as the encoder node's FAULT), its cause in the drive's own log line.

Both come once per control period (Get_Encoder_Estimates at the control rate, the TPDO on each SYNC), so a
pair is one period's; a frame that comes a cycle late pairs with the other's newest.
"""

from __future__ import annotations

import logging
from typing import Any, Callable

from hil.protocol.encoder_drive import DriveSpeed, EncoderDrive, SpeedJoin, make_encoder_drive
from hil.protocol.profile import ProfileIO

log = logging.getLogger("hil.service")
__all__ = ["SpeedJoin", "make_encoder_drive", "open_drives", "speed_routes"]


def speed_routes(drive: EncoderDrive | None, mon: Any) -> dict[type, Callable[[Any], None]]:
    """The link's routes of EncoderFb and DriveSpeed through a SpeedJoin into the monitor ``mon`` (none without an
    encoder drive: the EncoderFb's own route stands)."""
    if drive is None:
        return {}
    return SpeedJoin(drive.shaft, mon.take_encoder).routes()


def open_drives(profile: Any, drive: EncoderDrive | None, io: ProfileIO, mon: Any, route: dict) -> None:
    """The service's start: the motor drive's profile set up (its first feedback to the monitor ``mon``), then the
    encoder drive (its first speed, if the set-up brought one, on its ``route``); each blocking and bounded."""
    if profile is not None:
        profile.open(io)
        log.info("motor drive: %s set up", profile.describe())
        if profile.first_feedback is not None:
            mon.take_motor(profile.first_feedback)
    if drive is None:
        return
    drive.open(io)
    log.info("encoder drive: %s set up", drive.describe())
    if drive.first is not None and DriveSpeed in route:
        route[DriveSpeed](drive.first)
