"""Buses for the virtual hardware, on top of hil.protocol.bus (the project's bus factory).

    bridge = RemoteBridge(channel="hil0")    # python-can-remote server on ws://127.0.0.1:<port>/
    bus = open_bus(cfg.can, interface="virtual", channel="hil0", fast_virtual=True)
    hw = VirtualHardware(cfg, bus, scenario)  # other processes: can.Bus(interface="remote", channel=bridge.url)

``open_bus`` is ``hil.protocol.bus.open_bus`` (udp_multicast refused, loopback only for remote and
socketcand, one-line BusError), plus ``fast_virtual``: python-can's in-process virtual bus with a
cheaper per-receiver copy (``hil.protocol.bus.FastVirtualBus``), for the simulator's own end of a
virtual channel.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace
from typing import Any

import can

from hil.protocol.bridge import RemoteBridge
from hil.protocol.bus import FastVirtualBus
from hil.protocol.bus import open_bus as _open_bus
from hil.protocol.errors import BusError
from hil.settings.can import CanConfig

__all__ = ["BusError", "FastVirtualBus", "RemoteBridge", "open_bus"]


def open_bus(can_cfg: CanConfig, *, interface: str | None = None, channel: str | None = None,
             receive_ids: Iterable[int] | None = None, fast_virtual: bool = False) -> can.BusABC:
    """A bus for the simulator from a `can:` section, with interface/channel overrides."""
    cfg = can_cfg
    changes: dict[str, Any] = {}
    if interface:
        changes["interface"] = interface
    if channel is not None:
        changes["channel"] = str(channel)
    if changes:
        cfg = replace(cfg, **changes)
    if cfg.interface == "virtual" and fast_virtual and not cfg.config_context:
        return FastVirtualBus(channel=cfg.channel, receive_own_messages=cfg.receive_own_messages)
    return _open_bus(cfg, receive_ids=receive_ids)


