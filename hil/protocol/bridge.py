"""The python-can-remote server of one process's virtual channel (``RemoteBridge``), hardened for a daemon.

    bridge = RemoteBridge(channel="hil0", port=0)   # ws://127.0.0.1:<port>/, served from background threads
    bridge.url, bridge.clients, bridge.stats()        # clients connected now; dropped, refused, released
    bridge.close()

Every client (``can.Bus(interface="remote", channel=bridge.url)``) gets a bus on the in-process virtual
channel; frames sent by anyone on the channel go to every client, a client's frames go onto the channel.
python-can-remote 0.3.0's own server (``can_remote.server``) is used for the HTTP/websocket handshake
and the framing only; the per-client protocol is this module's, because that server

- sends to a client outside its ``try``: a client that died (``kill -9``) ends its send thread with a
  BrokenPipeError before ``bus.shutdown()``, so its bus stays on the channel and queues every frame
  for ever (about 0.55 MB/s at 1 kHz);
- queues without bound for a client that never reads (its send blocks on a full socket);
- passes on whatever a client sends, as fast as it sends it (a flood of 35 000 frames/s starves the
  process and backs up for seconds).

Here each client has a bounded queue (``queue_frames``: when it is full the oldest frame is dropped and
counted: a slow reader loses frames, never memory); a send that blocks for ``send_timeout`` s (a
client that stopped reading) or fails (a dead one) drops the client: its socket is closed, its bus
shut down and taken off the channel, one log line. What a client sends is limited to what the bus can
carry: ``max_rate`` frames per second (by default the bitrate over a minimal 47-bit frame), shared
among the clients connected (each may send its share, a short burst allowed), per second of the bus's
own time (``clock``: the wall clock by default; a simulator in lockstep passes its simulated time, so
a run at 10x real time may carry 10x the frames but a flood still gets no more per simulated period).
Frames beyond are read and dropped (counted, one log line), so a flood neither builds a backlog nor
reaches the channel faster than a real bus would carry it, nor takes a well-behaved client's share.
"""

from __future__ import annotations

import logging
import queue
import socket
import struct
import threading
import time
from typing import Any, Callable

import can

from hil.protocol.bus import FastVirtualBus
from hil.protocol.errors import BusError, ProtocolError
from hil.settings.can import CanConfig, is_loopback

log = logging.getLogger("hil.protocol.bridge")

MIN_FRAME_BITS = 47  # a 0-byte standard data frame without stuff bits, with the 3-bit intermission
QUEUE_FRAMES = 4096  # frames waiting for one client (under 2 MB); beyond, the oldest are dropped
SEND_TIMEOUT = 1.0  # s a send to one client may block before the client is dropped as stalled
SEND_BUFFER = 256 * 1024  # bytes of the kernel's send buffer per client (about 10 000 frames)
BURST = 0.05  # s of frames at max_rate a client may send at once
RECV_BUFFER = 64 * 1024  # bytes the kernel holds from one client: the backlog a flood leaves is small


def max_frame_rate(bitrate: float) -> float:
    """The most frames per second a classic CAN bus of ``bitrate`` bit/s carries (minimal frames)."""
    return bitrate / MIN_FRAME_BITS


class DroppingQueue(queue.Queue):
    """A bounded queue whose ``put`` never blocks the sender: when full, the oldest item is dropped and
    counted in ``dropped``. (A virtual bus's senders call ``put(block=True)``: one slow receiver must not
    stop the simulator.)"""

    def __init__(self, maxsize: int):
        super().__init__(maxsize)
        self.dropped = 0

    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        with self.mutex:
            if 0 < self.maxsize <= self._qsize():
                self._get()
                self.dropped += 1
            self._put(item)
            self.not_empty.notify()


class FrameReader:
    """The client -> bridge direction of a websocket (RFC 6455 frames, masked as a client sends them), read in
    chunks of up to 64 kB: ``frames()`` yields (opcode, payload) for each frame of the chunk, unmasking only
    the payloads the caller keeps (``keep(opcode)``), so a frame dropped unread costs its header's parse
    only. python-can-remote's own reader takes three socket calls and a per-byte unmasking loop per frame."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.buf = bytearray()

    def read(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for data and append what came; False once the peer has closed."""
        import select

        if not select.select([self.sock], [], [], timeout)[0]:
            return True
        chunk = self.sock.recv(65536)
        if not chunk:
            return False
        self.buf += chunk
        return True

    def frames(self, keep: Callable[[int], bool]) -> Any:
        buf = self.buf
        pos, n = 0, len(buf)
        while n - pos >= 2:
            b0, b1 = buf[pos], buf[pos + 1]
            length = b1 & 0x7F
            head = 2
            if length == 126:
                if n - pos < 4:
                    break
                length = int.from_bytes(buf[pos + 2:pos + 4], "big")
                head = 4
            elif length == 127:
                if n - pos < 10:
                    break
                length = int.from_bytes(buf[pos + 2:pos + 10], "big")
                head = 10
                if length > MAX_WS_FRAME:
                    raise ProtocolError(f"websocket frame of {length} bytes")
            masked = b1 & 0x80
            start = pos + head + (4 if masked else 0)
            end = start + length
            if end > n:
                break
            opcode = b0 & 0x0F
            if not b0 & 0x80:
                raise ProtocolError("fragmented websocket frame (python-can-remote never sends one)")
            payload = None
            if keep(opcode):
                payload = bytes(buf[start:end])
                if masked and length:
                    mask = bytes(buf[start - 4:start]) * (length // 4 + 1)
                    payload = (int.from_bytes(payload, "big") ^ int.from_bytes(mask[:length], "big")).to_bytes(
                        length, "big")
            pos = end
            yield opcode, payload
        del buf[:pos]


MAX_WS_FRAME = 1 << 20  # bytes: a CAN frame's websocket frame is 25; an event a few hundred


def bounded_virtual_bus(channel: str, frames: int, **kwargs: Any) -> can.BusABC:
    """python-can's virtual bus on ``channel`` (``FastVirtualBus``: its sends copy cheaply) whose receive
    queue holds at most ``frames`` frames (the oldest dropped beyond, ``bus.queue.dropped``); it never
    blocks a sender on the channel."""
    from can.interfaces.virtual import channels_lock

    bus = FastVirtualBus(channel=channel, **kwargs)
    q = DroppingQueue(frames)
    with channels_lock:
        ch = bus.channel
        for i, other in enumerate(ch):
            if other is bus.queue:
                ch[i] = q
                break
        bus.queue = q
    return bus


class _Client:
    """One websocket client of the bridge: its bus, its two threads (to the client, from the client)."""

    def __init__(self, bridge: "RemoteBridge", websocket: Any, sock: socket.socket, name: str):
        from can_remote.protocol import RemoteProtocolBase

        self.bridge = bridge
        self.name = name
        self.sock = sock
        self.proto = RemoteProtocolBase(websocket)
        self.ws = websocket
        self.running = False
        self.bus: can.BusABC | None = None
        self.refused = 0  # frames beyond max_rate, read and dropped
        self.why = ""

    # --- set-up ------------------------------------------------------------------------------------
    def open(self) -> bool:
        event = self.proto.recv(5.0)
        if not isinstance(event, dict) or event.get("type") != "bus_request":
            self.why = "no bus request"
            return False
        b = self.bridge
        config = dict(event.get("payload", {}).get("config", {}) or {})
        rx_own = bool(config.get("receive_own_messages", False))
        try:
            if b.interface == "virtual":
                self.bus = bounded_virtual_bus(b.channel, b.queue_frames, receive_own_messages=rx_own)
            else:
                self.bus = can.Bus(interface=b.interface, channel=b.channel)
        except Exception as exc:
            self.why = f"bus: {exc}"
            self._close_socket(1011, str(exc))
            return False
        self.proto.send("bus_response", {"channel_info": self.bus.channel_info})
        self.running = True
        return True

    # --- the two directions ------------------------------------------------------------------------
    def to_client(self) -> None:
        """Frames of the channel -> the client; a failed or blocked (send_timeout) send drops the client."""
        bus, send = self.bus, self.proto.send_msg
        try:
            while self.running:
                msg = bus.recv(0.25)
                if msg is not None:
                    send(msg)
        except Exception as exc:  # BrokenPipeError, ConnectionResetError, a send timeout (EAGAIN), ...
            if self.running:
                self.why = self.why or _why(exc)
        finally:
            self.running = False
            self._close_socket()  # unblocks the receiving thread

    def from_client(self) -> None:
        """The client's frames -> the channel: at most its share of max_rate frames per second of the bus's
        own time (token bucket, burst BURST s); beyond, read and dropped unparsed (FrameReader)."""
        from can_remote.protocol import BINARY_MSG_STRUCT, BINARY_MESSAGE_TYPE

        b = self.bridge
        bus, clock = self.bus, b.clock
        cap = max(8.0, b.max_rate * BURST)
        state = {"tokens": cap, "last": clock()}
        reader = FrameReader(self.sock)
        unpack = BINARY_MSG_STRUCT.unpack_from
        flags_of = (0x1, 0x2, 0x4, 0x8, 0x10, 0x20)

        def keep(opcode: int) -> bool:
            """A binary frame (a CAN frame) is kept only while the client has tokens; any other opcode is."""
            if opcode != 0x2:
                return True
            if state["tokens"] < 1.0:
                now = clock()
                if now > state["last"]:  # a share of what the bus carries in the time since (clients now)
                    state["tokens"] = min(cap, state["tokens"] + (now - state["last"]) * b.max_rate
                                          / max(1, len(b._clients)))
                state["last"] = now
                if state["tokens"] < 1.0:
                    self.refused += 1
                    if self.refused == 1 or self.refused % 100_000 == 0:
                        log.warning("bridge: client %s sends more than its share of what the bus carries "
                                    "(%.0f frames/s): %d frames dropped so far", self.name, b.max_rate, self.refused)
                    return False
            state["tokens"] -= 1.0
            return True

        try:
            while self.running:
                if not reader.read(0.25):
                    break  # the client closed its side
                for opcode, payload in reader.frames(keep):
                    if payload is None:
                        continue  # a CAN frame over the client's share: dropped unread
                    if opcode == 0x2:
                        if payload and payload[0] == BINARY_MESSAGE_TYPE and len(payload) >= 15:
                            ts, arb_id, dlc, flags = unpack(payload, 1)
                            ext, rtr, err, fd, brs, esi = (bool(flags & f) for f in flags_of)
                            bus.send(can.Message(timestamp=ts, arbitration_id=arb_id, dlc=dlc, is_extended_id=ext,
                                                 is_remote_frame=rtr, is_error_frame=err, is_fd=fd, bitrate_switch=brs,
                                                 error_state_indicator=esi, data=payload[15:], check=False))
                    elif opcode == 0x1:
                        self._event(payload)
                    elif opcode == 0x9:  # PING
                        self.ws.send_frame(0xA, payload)
                    elif opcode == 0x8:  # CLOSE
                        self.running = False
                        break
        except Exception as exc:  # a reset connection, a malformed frame, a closed bus
            if self.running:
                self.why = self.why or _why(exc)
        finally:
            self.running = False

    def _event(self, payload: bytes) -> None:
        """A JSON event of a client of the text protocol (can.json.v1): its CAN messages go onto the channel;
        periodic tasks are not offered (a simulator's bus has no use for them)."""
        import json

        event = json.loads(payload.decode("utf-8"))
        if isinstance(event, dict) and event.get("type") == "message":
            self.bus.send(can.Message(**event["payload"]))

    # --- tear-down ---------------------------------------------------------------------------------
    def _close_socket(self, status: int | None = None, reason: str = "") -> None:
        try:
            if status is not None and not self.ws.closed:
                self.ws.close(status, reason)
        except Exception:
            pass
        self.ws.closed = True
        for how in (socket.SHUT_RDWR,):
            try:
                self.sock.shutdown(how)
            except OSError:
                pass
        try:
            self.sock.close()
        except OSError:
            pass

    def release(self) -> None:
        if self.bus is not None:
            q = getattr(self.bus, "queue", None)
            self.bridge._dropped_frames += getattr(q, "dropped", 0)
            try:
                self.bus.shutdown()
            except Exception:  # pragma: no cover - best effort
                pass
            self.bus = None
        self.bridge._refused_frames += self.refused


def _why(exc: BaseException) -> str:
    if isinstance(exc, BlockingIOError) or isinstance(exc, socket.timeout):
        return f"stalled (a send blocked for more than {SEND_TIMEOUT:g} s)"
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


class RemoteBridge:
    """A python-can-remote server on a loopback address, served from background threads.

    Every client (``can.Bus(interface="remote", channel=bridge.url)``) gets a bus of
    ``interface``/``channel`` inside this process; with the default ``virtual`` they all share the
    frames of the in-process virtual channel, so the process hosting the bridge can also use that
    channel directly (``can.Bus(interface="virtual", channel=...)``) at in-process speed.
    Port 0 picks a free port (see ``url``). ``bitrate`` sets the default ``max_rate``.
    """

    def __init__(self, channel: str = "hil0", interface: str = "virtual", host: str = "127.0.0.1", port: int = 0,
                 *, bitrate: float = 1_000_000, max_rate: float | None = None, queue_frames: int = QUEUE_FRAMES,
                 send_timeout: float = SEND_TIMEOUT, send_buffer: int = SEND_BUFFER,
                 clock: Callable[[], float] = time.monotonic):
        if not is_loopback(host):
            raise ProtocolError(f"RemoteBridge host {host!r}: must be a loopback address (127.0.0.1, ::1)")
        try:
            from can_remote.server import ClientRequestHandler, RemoteServer
        except ImportError:
            raise BusError("the remote transport needs python-can-remote (pip install python-can-remote)") from None
        self.host = host
        self.channel = channel
        self.interface = interface
        self.max_rate = float(max_rate) if max_rate else max_frame_rate(bitrate)
        self.clock = clock  # the bus's own time, s (the rate limit's time base)
        self.queue_frames = int(queue_frames)
        self.send_timeout = float(send_timeout)
        self.send_buffer = int(send_buffer)
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._dropped_clients = 0
        self._dropped_frames = 0
        self._refused_frames = 0
        self._served = 0
        bridge = self

        class Handler(ClientRequestHandler):
            def start_websocket(self) -> None:
                try:
                    bridge._serve(self)
                finally:
                    self.close_connection = True  # the socket is gone: no next HTTP request on it

            def finish(self) -> None:
                try:
                    super().finish()
                except (OSError, ValueError):  # flushing a socket the client already closed
                    pass

        class Server(RemoteServer):
            def handle_error(self, request: Any, client_address: Any) -> None:
                """A connection that failed outside a client's protocol (a bad handshake, a reset): one
                line, not socketserver's traceback on stderr."""
                import sys

                exc = sys.exc_info()[1]
                log.warning("bridge: connection from %s failed: %s", client_address[0], _why(exc) if exc else "?")

        try:
            self._server = Server(host=host, port=port, interface=interface, channel=channel)
        except OSError as exc:
            raise BusError(f"RemoteBridge on {host}:{port}: {exc.strerror or exc}") from None
        self._server.RequestHandlerClass = Handler
        self.port = int(self._server.server_port)
        self._thread = threading.Thread(target=self._server.serve_forever, name="can-remote-bridge", daemon=True)
        self._thread.start()

    # --- one client (on its handler's thread) -------------------------------------------------------
    def _serve(self, handler: Any) -> None:
        from can_remote.websocket import WebSocket, get_accept_key

        handler.send_response(101)
        handler.send_header("Upgrade", "WebSocket")
        handler.send_header("Connection", "Upgrade")
        handler.send_header("Sec-WebSocket-Accept", get_accept_key(handler.headers["Sec-WebSocket-Key"]))
        protocols = [p.strip() for p in handler.headers.get("Sec-WebSocket-Protocol", "can.json.v1").split(",")]
        protocol = "can.binary+json.v1" if "can.binary+json.v1" in protocols else "can.json.v1"
        handler.send_header("Sec-WebSocket-Protocol", protocol)
        handler.end_headers()
        sock = handler.request
        # a send that cannot go out within send_timeout fails (EAGAIN) instead of blocking for ever: the
        # kernel's send timeout, so the receiving thread's blocking reads are untouched
        sec = int(self.send_timeout)
        usec = int(round((self.send_timeout - sec) * 1e6))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, struct.pack("ll", sec, usec))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.send_buffer)  # what the kernel holds for it
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER)  # ... and from it
        ws = WebSocket(None, protocol, sock=sock)
        name = handler.address_string() + f":{handler.client_address[1]}"
        client = _Client(self, ws, sock, name)
        try:
            if not client.open():
                log.warning("bridge: client %s refused: %s", name, client.why)
                return
            with self._lock:
                self._clients.append(client)
                self._served += 1
            log.info("bridge: client %s connected", name)
            sender = threading.Thread(target=client.to_client, name=f"bridge-to-{name}", daemon=True)
            sender.start()
            client.from_client()
            sender.join(self.send_timeout + 1.0)
        finally:
            with self._lock:  # the count with the removal: clients and stats() never disagree in between
                if client in self._clients:
                    self._clients.remove(client)
                if client.why:
                    self._dropped_clients += 1
            client.running = False
            client._close_socket()
            client.release()
            if client.why:
                log.warning("bridge: client %s dropped (%s); its bus released", name, client.why)
            else:
                log.info("bridge: client %s disconnected; its bus released", name)

    # --- the bridge ---------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}/"

    @property
    def clients(self) -> int:
        """How many python-can-remote (websocket) clients are connected now."""
        with self._lock:
            return len(self._clients)

    def stats(self) -> dict[str, int]:
        """Clients served and dropped (dead or stalled); frames dropped for slow readers (queue full) and
        refused from fast senders (over max_rate), of the clients gone so far and those connected now."""
        with self._lock:
            live = list(self._clients)
            return {"served": self._served, "connected": len(live), "dropped_clients": self._dropped_clients,
                    "dropped_frames": self._dropped_frames + sum(getattr(getattr(c.bus, "queue", None), "dropped", 0)
                                                                for c in live),
                    "refused_frames": self._refused_frames + sum(c.refused for c in live)}

    def config(self, base: CanConfig | None = None) -> CanConfig:
        """A CanConfig for a client of this bridge (interface remote, channel = url)."""
        from dataclasses import replace

        return replace(base or CanConfig(), interface="remote", channel=self.url)

    def close(self) -> None:
        """Stop serving; every client's socket closed and its bus released."""
        self._server.shutdown()
        self._server.server_close()
        with self._lock:
            live = list(self._clients)
        for client in live:
            client.running = False
            client._close_socket(1001, "server closing")
        self._thread.join(timeout=2.0)

    def __enter__(self) -> "RemoteBridge":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
