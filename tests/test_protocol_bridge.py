"""The python-can-remote bridge (hil.protocol.bridge.RemoteBridge) as a daemon needs it: a dead or stalled
client is dropped and its bus released, what it queues is bounded, and a flooding client gets no more than
its share of what the bus carries (issue 13 items 1 and 6)."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import textwrap
import time

import can
from can.interfaces.virtual import channels
from conftest import ROOT
from rigs import channel

from hil.protocol.bridge import RemoteBridge
from hil.protocol.bus import FastVirtualBus

FRAME = can.Message(arbitration_id=0x180, data=bytes(8), is_extended_id=False)


def _wait(cond, limit: float) -> float:
    """Seconds until ``cond()`` held (AssertionError after ``limit``)."""
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > limit:
            raise AssertionError(f"not within {limit} s")
        time.sleep(0.01)
    return time.monotonic() - t0


def test_a_client_that_never_reads_is_dropped_its_queue_bounded_and_its_bus_released():
    """Fact: a client that stops reading while frames keep coming is dropped once a send to it blocks for
    send_timeout (here 0.3 s); meanwhile its queue holds at most queue_frames frames (the oldest dropped and
    counted, never the process's memory); then its bus is off the channel (was: python-can-remote's server
    queued for it without bound: 71 -> 181 MB in 40 s)."""
    ch = channel("stall")
    with RemoteBridge(channel=ch, send_timeout=0.3, send_buffer=16384, queue_frames=500) as bridge:
        host = FastVirtualBus(channel=ch)
        client = can.Bus(interface="remote", channel=bridge.url)
        try:
            client.remote_protocol._ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            _wait(lambda: bridge.clients == 1, 5.0)
            assert len(channels[ch]) == 2  # the host's queue and the client's
            t0 = time.monotonic()
            longest = 0
            while bridge.clients and time.monotonic() - t0 < 10.0:
                for _ in range(200):
                    host.send(FRAME)
                longest = max([longest] + [q.qsize() for q in channels[ch] if q is not host.queue])
                time.sleep(0.001)
            assert bridge.clients == 0
            assert longest <= 500
            st = bridge.stats()
            assert st["dropped_clients"] == 1 and st["dropped_frames"] > 0
            assert len(channels[ch]) == 1  # only the host's own queue: the client's bus is released
        finally:
            host.shutdown()
            try:
                client.shutdown()
            except OSError:  # python-can-remote's client closing a socket the bridge already closed
                client._is_shutdown = True


def test_a_killed_client_releases_its_bus():
    """Fact: a client process killed with SIGKILL while it exchanges frames is gone from the bridge within
    2 s and its bus is off the channel (was: never released: +0.55 MB/s for ever)."""
    ch = channel("kill")
    with RemoteBridge(channel=ch) as bridge:
        host = FastVirtualBus(channel=ch)
        child = textwrap.dedent(f"""
            import sys, time
            sys.path.insert(0, {ROOT!r})
            import can
            bus = can.Bus(interface="remote", channel={bridge.url!r})
            print("up", flush=True)
            while True:
                bus.send(can.Message(arbitration_id=0x100, data=bytes(6), is_extended_id=False))
                bus.recv(0.001)
        """)
        proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            assert proc.stdout.readline().strip() == "up"
            _wait(lambda: bridge.clients == 1, 5.0)
            for _ in range(50):
                host.send(FRAME)
            proc.send_signal(signal.SIGKILL)
            proc.wait(5.0)
            for _ in range(200):  # the host keeps sending, as a simulator does
                host.send(FRAME)
                time.sleep(0.002)
            _wait(lambda: bridge.clients == 0, 2.0)
            _wait(lambda: len(channels[ch]) == 1, 1.0)
        finally:
            proc.kill()
            host.shutdown()


def test_a_flooding_client_gets_no_more_than_its_share_of_the_bus_and_its_backlog_drains_fast():
    """Fact: per second of the bus's own time (the clock the bridge is given: a simulator passes its
    simulated time) the clients together get at most max_rate frames onto the channel, each its share (a
    burst of BURST s allowed); with the bus time frozen, a client sending 5000 frames as fast as it can gets
    only its burst through, a second client's 20 frames all pass, and the flood's frames have all been read
    (passed or dropped) within 1 s of its last send (was: 9-17 s of backlog)."""
    ch = channel("flood")
    bus_time = [0.0]
    with RemoteBridge(channel=ch, max_rate=1000.0, clock=lambda: bus_time[0]) as bridge:
        host = FastVirtualBus(channel=ch)
        flooder = can.Bus(interface="remote", channel=bridge.url)
        polite = can.Bus(interface="remote", channel=bridge.url)
        try:
            _wait(lambda: bridge.clients == 2, 5.0)
            for _ in range(5000):
                flooder.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
            for k in range(20):
                polite.send(can.Message(arbitration_id=0x100, data=bytes([k]) * 6, is_extended_id=False))
            sent_at = time.monotonic()
            drained = _wait(lambda: bridge.stats()["refused_frames"] + _count(host, 0x123) >= 5000, 5.0)
            assert time.monotonic() - sent_at < 1.0 and drained < 1.0
            _wait(lambda: _count(host, 0x100) >= 20, 2.0)
            assert _count(host, 0x123) == 50  # the burst: 1000 frames/s x 0.05 s, and no bus time since
            assert _count(host, 0x100) == 20
            bus_time[0] += 1.0  # one second of bus time: a share (of two clients) of 1000 frames, up to a burst
            for _ in range(1000):
                flooder.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
            _wait(lambda: bridge.stats()["refused_frames"] + _count(host, 0x123) >= 6000, 5.0)
            assert _count(host, 0x123) == 100
        finally:
            for b in (flooder, polite, host):
                b.shutdown()


_SEEN: dict[tuple[int, int], int] = {}


def _count(bus: can.BusABC, frame_id: int) -> int:
    """Frames of ``frame_id`` received on ``bus`` so far (reads what is waiting)."""
    while True:
        msg = bus.recv(0)
        if msg is None:
            break
        key = (id(bus), msg.arbitration_id)
        _SEEN[key] = _SEEN.get(key, 0) + 1
    return _SEEN.get((id(bus), frame_id), 0)
