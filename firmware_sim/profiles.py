"""The drive-profile seam, the virtual hardware's side: the motor drive the config names, on the bus.

``drivers.motor.protocol: native`` is drive.dbc's MotorDriver (``firmware_sim.drivers``, no node object
here: the hardware's own MotorFb / DriveCmd path). Every other protocol is a ``DriveNode`` registered in
``DRIVES``: it wraps the same ``MotorDriver`` (``core``: the torque setpoint to the plant, the encoder and
speed estimate, the protections, the injected faults, power off and boot), so the plant, the scenario's
faults and the encoders act on it as on the native drive; the node adds the protocol: it takes the frames
of its ids, answers what it answers at once (an SDO, an NMT command), drives the core's state and command
from them, and gives the frames it sends after each plant period. The hardware
(``firmware_sim.hardware``)::

    node = make_drive(cfg, core, period, lockstep)   # None for native
    node.ids                                         # the arbitration ids it takes
    frames = node.receive(msg, t)                    # one frame in (simulated time t): frames sent at once
    frames = node.emit(t)                            # after the plant period ending at t: its frames

The core's own command watchdog (drive.dbc's DriveCmd timeout) is the node's to set: a node whose protocol
has its own last line (CiA 402's heartbeat consumer) switches it off and trips the core itself.
"""

from __future__ import annotations

from typing import Any, Sequence

import can


from firmware_sim.drivers import MotorDriver

# drivers.motor.protocol -> "module:class" of its DriveNode
DRIVES: dict[str, str] = {"cia402": "firmware_sim.cia402:Cia402Drive", "odrive": "firmware_sim.odrive:ODriveNode"}


class DriveNode:
    """A motor drive of a protocol other than drive.dbc's, around the MotorDriver ``core``."""

    protocol = ""

    def __init__(self, cfg: Any, core: MotorDriver, period: float, lockstep: bool):
        self.cfg = cfg
        self.core = core
        self.period = period
        self.lockstep = lockstep
        self.node_id = cfg.drivers.motor.node_id
        self.ids: frozenset[int] = frozenset()

    @classmethod
    def ids_for(cls, cfg: Any) -> frozenset[int]:
        """The arbitration ids a node of ``cfg`` takes (a bus's receive filter)."""
        raise NotImplementedError

    def receive(self, msg: can.Message, t: float) -> Sequence[can.Message]:
        raise NotImplementedError

    def emit(self, t: float) -> Sequence[can.Message]:
        raise NotImplementedError


def _drive_class(protocol: str) -> type[DriveNode] | None:
    from hil.protocol.profile import registered

    return registered(DRIVES, protocol, "virtual drive")


def drive_ids(cfg: Any) -> frozenset[int]:
    """The ids the motor drive node of ``cfg`` takes (empty for native: drive.dbc's own)."""
    cls = _drive_class(cfg.drivers.motor.protocol)
    return frozenset() if cls is None else cls.ids_for(cfg)


def make_drive(cfg: Any, core: MotorDriver, period: float, lockstep: bool) -> DriveNode | None:
    """The motor drive node ``cfg`` names around ``core`` (None: the native drive.dbc MotorDriver)."""
    cls = _drive_class(cfg.drivers.motor.protocol)
    return None if cls is None else cls(cfg, core, period, lockstep)


class EncoderDriveSim:
    """The encoder drive (``drivers.encoder_drive``, hil.protocol.encoder_drive): a second drive node of its
    protocol around a MotorDriver ``core`` of its own whose encoder reads the plant's ``shaft`` (w_f: the
    flywheel, w_o: the output) with the encoder node's model (drivers.encoder: cpr, speed_window, estimator).
    It drives nothing: the core's torque never reaches the plant, its speed limit is off (the shaft is not the
    motor's), and an ODrive axis' watchdog is off (``enable_watchdog`` False: the service sends it nothing)."""

    node_name = "EncoderDrive"  # a scenario's silence / restart of it (hil.scenario NODES)

    def __init__(self, cfg: Any, period: float, lockstep: bool, listener: Any = None):
        import dataclasses
        import math

        from hil.protocol.encoder_drive import drive_view

        view = drive_view(cfg)
        enc = cfg.drivers.encoder
        drv = dataclasses.replace(view.drivers.motor, speed_window=enc.speed_window,
                                  speed_estimator=enc.speed_estimator, pll_bandwidth=enc.pll_bandwidth)
        self.shaft = cfg.drivers.encoder_drive.shaft
        self.core = core = MotorDriver(dataclasses.replace(cfg.motor, encoder_cpr=enc.cpr), drv, period, listener)
        core.node = self.node_name
        core.w_trip = math.inf
        self.node = make_drive(view, core, period, lockstep)
        if hasattr(self.node, "watchdog_timeout"):
            self.node.watchdog_timeout = math.inf
        self.ids = self.node.ids  # (a CiA 402 node updates its set in place)

    def theta(self, plant: Any) -> float:
        return plant.th_f if self.shaft == "w_f" else plant.th_o

    def seed(self, plant: Any) -> None:
        core = self.core
        core.encoder.seed(self.theta(plant), plant.w_f if self.shaft == "w_f" else plant.w_o)
        core.w = core.encoder.speed
        core.check(plant.t)

    def measure(self, t: float, plant: Any, stuck: bool = False, lost: bool = False) -> None:
        self.core.measure(t, self.theta(plant), 0.0, stuck=stuck, lost=lost)

    def receive(self, msg: can.Message, t: float) -> Sequence[can.Message]:
        return self.node.receive(msg, t)  # (each node sees its core's power itself: off, nothing; back, a boot)

    def emit(self, t: float) -> Sequence[can.Message]:
        return self.node.emit(t)


def make_encoder_drive(cfg: Any, period: float, lockstep: bool, listener: Any = None) -> EncoderDriveSim | None:
    """The encoder drive of ``cfg`` (None without drivers.encoder_drive)."""
    return None if cfg.drivers.encoder_drive is None else EncoderDriveSim(cfg, period, lockstep, listener)


def encoder_drive_ids(cfg: Any) -> frozenset[int]:
    """The ids the encoder drive of ``cfg`` takes (empty without one)."""
    if cfg.drivers.encoder_drive is None:
        return frozenset()
    from hil.protocol.encoder_drive import drive_view

    view = drive_view(cfg)
    return _drive_class(view.drivers.motor.protocol).ids_for(view)
