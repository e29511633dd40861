"""Buses for the virtual hardware, on top of hil.protocol.bus (the project's bus factory).

    bridge = RemoteBridge(channel="hil0")    # python-can-remote server on ws://127.0.0.1:<port>/
    bus = open_bus(cfg.can, interface="virtual", channel="hil0", fast_virtual=True)
    hw = VirtualHardware(cfg, bus, scenario)  # other processes: can.Bus(interface="remote", channel=bridge.url)

``open_bus`` is ``hil.protocol.bus.open_bus`` (udp_multicast refused, loopback only for remote and
socketcand, one-line BusError), plus ``fast_virtual``: python-can's in-process virtual bus with a
cheaper per-receiver copy (``FastVirtualBus``), for the simulator's own end of a virtual channel.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Iterable
from dataclasses import replace
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

from hil.protocol.bus import RemoteBridge
from hil.protocol.bus import open_bus as _open_bus
from hil.protocol.errors import BusError
from hil.settings.can import CanConfig

__all__ = ["BusError", "FastVirtualBus", "RemoteBridge", "open_bus"]


class FastVirtualBus(VirtualBus):
    """python-can's in-process ``virtual`` bus (same channel registry: it interoperates with every other
    VirtualBus on the channel, and with python-can-remote clients of a RemoteBridge on it), whose
    ``send`` builds each receiver's copy with the Message constructor instead of ``copy.deepcopy``
    (about 2 us instead of 6 us a frame). Delivery, order and timestamps as VirtualBus."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        ts = msg.timestamp if self.preserve_timestamps else time.time()
        own = self.queue
        data = bytes(msg.data)
        all_sent = True
        for q in self.channel:
            if q is own and not self.receive_own_messages:
                continue
            m = can.Message(timestamp=ts, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                            is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                            channel=self.channel_id, dlc=msg.dlc, data=data, is_fd=msg.is_fd,
                            is_rx=q is not own, bitrate_switch=msg.bitrate_switch,
                            error_state_indicator=msg.error_state_indicator, check=False)
            try:
                q.put(m, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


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


