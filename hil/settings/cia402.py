"""The `drivers.motor.cia402:` section: a CiA 402 (CANopen) motor drive, as the controller reaches it
(``drivers.motor.protocol: cia402``; docs/drives.md). All keys optional::

    cia402:
      master_node_id: 127        # the controller's own CANopen node id (1..127): its heartbeat goes out
                                 #   on 0x700 + this id, the id the drive's heartbeat consumer 0x1016 watches
      heartbeat_period: 0.004    # s between the controller's heartbeats (sent from the control loop itself);
                                 #   the drive's consumer time is drivers.motor.watchdog_timeout (the drive's
                                 #   last line, docs/safety.md): the drive's last news of the controller is up
                                 #   to one heartbeat period old when the controller stalls, so service.watchdog.
                                 #   lost_time + heartbeat_period must be at most watchdog_timeout (check-config)
      abort_connection: fault    # 0x6007, the drive's reaction when the controller's heartbeat stops:
                                 #   fault (1: Fault, latched until a fault reset) | disable_voltage (2) |
                                 #   quick_stop (3)
      sync_cob_id: 0x80          # COB-ID of the SYNC the controller produces every cycle (0x1005 of the
                                 #   drive, written at start); CiA 301's default 0x80 is drive.dbc's Sync: on a
                                 #   bus where the native Sync also runs (lockstep, service.sync) move it
      velocity_unit: 1.0471975511965976e-4   # rad/s per unit of 0x606C velocity actual value: 0.001 rpm
                                 #   (2 pi / 60 / 1000; an rpm drive: 0.10471975511965977)
      sdo_timeout: 0.5           # s the controller waits for one SDO answer at start
      start_timeout: 5.0         # s the start's set-up (NMT, SDO mapping, mode check) may take in all
      eds: ""                    # the drive's EDS file; "" = the shipped virtual drive's dbc/cia402_drive.eds
      rated_torque: 0.0          # N m, the drive's rated torque 0x6076 as commissioned (0: not stated). Set, the
                                 #   service's start refuses a drive whose 0x6076 differs (by over 1 mN m), and a
                                 #   listener (hil monitor, hil report of a CAN log) scales 0x6077 by it without
                                 #   having heard the start's SDO; 0: a listener knows it only from that SDO answer

Units: the target torque 0x6071 and the torque actual value 0x6077 are per mille of the rated torque
0x6076 (mN m), which the controller reads from the drive at start; the statusword/controlword follow
CiA 402. ``firmware_sim`` plays such a drive from the same section (its node id drivers.motor.node_id).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.schema import Section

ABORT_CONNECTION = {"fault": 1, "disable_voltage": 2, "quick_stop": 3}  # 0x6007 option codes (CiA 402)
RPM_MILLI = 2 * math.pi / 60 / 1000  # rad/s per 0.001 rpm


@dataclass(frozen=True)
class Cia402Config:
    master_node_id: int = 127
    heartbeat_period: float = 0.004  # s
    abort_connection: str = "fault"
    sync_cob_id: int = 0x80
    velocity_unit: float = RPM_MILLI  # rad/s per unit
    sdo_timeout: float = 0.5  # s
    start_timeout: float = 5.0  # s
    eds: str = ""
    rated_torque: float = 0.0  # N m (0: not stated)


def load_cia402(sec: Section) -> Cia402Config:
    """Validate a `drivers.motor.cia402:` section (problems recorded in ``sec.problems``)."""
    d = Cia402Config()
    out = Cia402Config(
        master_node_id=sec.number("master_node_id", d.master_node_id, integer=True, lo=1, hi=127),
        heartbeat_period=sec.number("heartbeat_period", d.heartbeat_period, lo=0.001, hi=65.535),
        abort_connection=sec.choice("abort_connection", tuple(ABORT_CONNECTION), d.abort_connection),
        sync_cob_id=sec.number("sync_cob_id", d.sync_cob_id, integer=True, lo=1, hi=0x7FF),
        velocity_unit=sec.number("velocity_unit", d.velocity_unit, positive=True, hi=1e3),
        sdo_timeout=sec.number("sdo_timeout", d.sdo_timeout, lo=0.001, hi=60.0),
        start_timeout=sec.number("start_timeout", d.start_timeout, lo=0.01, hi=600.0),
        eds=sec.string("eds", d.eds),
        rated_torque=sec.number("rated_torque", d.rated_torque, lo=0.0, hi=1e5),
    )
    sec.finish()
    return out
