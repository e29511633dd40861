"""Virtual hardware: motor driver, clutch driver and encoders on CAN, stepping hil.model.

It speaks ``dbc/drive.dbc`` through hil.protocol's codec (E2E profile 2 on every frame) on any python-can
bus, and steps the same model as ``hil simulate`` with the torque and coil current the drivers deliver.

One process, lockstep (a bench; deterministic, as fast as the CPU allows)::

    from firmware_sim import VirtualHardware
    cfg = load_config("configs/paper-viscous.yaml")  # hil.config: its drivers: section is cfg.drivers
    hw = VirtualHardware(cfg, bus, scenario)         # bus: can.Bus(interface="virtual", ...)
    hw.start()              # cycle 0: MotorFb, EncoderFb, ClutchFb, then Sync(cycle=0)
    for k in range(n):
        controller.cycle()  # reads the feedback and the Sync, sends StateRequest/DriveCmd
        hw.step()           # = hw.poll() (consume the commands) + hw.advance() (one period, frames, Sync)
    hw.truth()              # the plant's true values (for `_true` telemetry columns)

Own process: ``firmware-sim --config C [--scenario S] --serve-remote PORT`` (python-can-remote server
on 127.0.0.1 sharing the simulator's virtual channel), or ``--interface socketcan --channel vcan0``;
``--clock lockstep|realtime``. Loops: ``runtime.run_lockstep`` / ``runtime.run_realtime``.

The `drivers:` section's schema is hil.settings.drivers (read with the config by hil.config).
The `faults:` list's schema is hil.scenario (FaultInjection, read with the scenario).
Modules: faults (the schedule of the scenario's faults), encoder, drivers
(pure state machines), plant, hardware (VirtualHardware), runtime (loops, signals), transport (buses),
cli (``firmware-sim``).
"""

import os

# one BLAS thread (before this package imports numpy; a value the user set wins): as hil.cli_common does for
# every command line, here also for ``firmware-sim``, whose process imports this package first
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from firmware_sim.drivers import ClutchDriver, EncoderNode, MotorDriver, Transition
from firmware_sim.faults import FaultSchedule
from firmware_sim.hardware import HardwareStats, VirtualHardware
from firmware_sim.plant import Truth, VirtualPlant

__all__ = [
    "ClutchDriver",
    "EncoderNode",
    "FaultSchedule",
    "HardwareStats",
    "MotorDriver",
    "Transition",
    "Truth",
    "VirtualPlant",
    "VirtualHardware",
]
