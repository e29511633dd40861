"""Bus factory and `can:` settings: virtual, python-can-remote across processes on 127.0.0.1, socketcan if present."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time
import uuid

import can
import pytest

from conftest import ROOT, edited
from rigs import socketcan_available, tcp_listening
from hil.config import parse_config
from hil.errors import ConfigError
from hil.protocol import messages as M
from hil.protocol.bridge import RemoteBridge
from hil.protocol.bus import bus_kwargs, drain, filters_for, open_bus
from hil.protocol.codec import get_codec
from hil.protocol.errors import BusError, ProtocolError
from hil.settings.can import CanConfig


def channel() -> str:
    return f"hil-test-{uuid.uuid4().hex[:8]}"


def recv_until(bus: can.BusABC, n: int, timeout: float = 3.0) -> list[can.Message]:
    out: list[can.Message] = []
    end = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        msg = bus.recv(0.05)
        if msg is not None:
            out.append(msg)
    return out


# --- settings ---------------------------------------------------------------------------------------


def test_defaults_without_a_can_section():
    """Fact: a config without `can:` runs on the in-process virtual bus at 1 Mbit/s; E2E: MaxDeltaCounter 3
    (two lost frames in a row do not discard the next good one), resynchronisation after 0.5 s of silence."""
    data = edited()
    data.pop("can", None)
    c = parse_config(data).can
    assert (c.interface, c.channel, c.bitrate, c.receive_own_messages, c.fd) == ("virtual", "hil0", 1_000_000,
                                                                                 False, False)
    assert (c.e2e_max_delta_counter, c.e2e_resync_after, c.e2e_fault_threshold, c.timeout_cycles,
            c.timeouts) == (3, 0.5, 3, 3, ())


@pytest.mark.parametrize(
    "can_section, key, words",
    [
        ({"interface": "udp_multicast"}, "can.interface", "multicast"),
        ({"interface": "nosuchbus"}, "can.interface", "python-can interface"),
        ({"fd": True}, "can.fd", "classic CAN"),
        ({"bitrate": 2_000_000}, "can.bitrate", "<= 1e+06"),
        ({"interface": "remote", "channel": "ws://10.0.0.5:54701/"}, "can.channel", "loopback"),
        ({"interface": "remote", "channel": "hil0"}, "can.channel", "ws://HOST:PORT/"),
        ({"interface": "remote", "channel": "ws://127.0.0.1:99999/"}, "can.channel", "port 1..65535"),
        ({"interface": "remote", "channel": "ws://10.0.0.5:54701/"}, "can.channel", "allow_remote_host"),
        ({"interface": "socketcand", "host": "192.168.1.2"}, "can.host", "loopback"),
        ({"timeouts": {"MotorFb": -1}}, "can.timeouts.MotorFb", "must be > 0"),
        ({"e2e_max_delta_counter": 15}, "can.e2e_max_delta_counter", "<= 14"),
        ({"e2e_resync_after": -1}, "can.e2e_resync_after", ">= 0"),
        ({"e2e_resync_after": float("inf")}, "can.e2e_resync_after", "finite"),
        ({"dbc": "nowhere.dbc"}, "can.dbc", "no such DBC file"),
        ({"bogus": 1}, "can.bogus", "unknown key"),
    ],
)
def test_bad_can_settings_name_the_key(can_section, key, words):
    """Fact: each bad `can:` value is one problem line naming the key, the value and the rule."""
    with pytest.raises(ConfigError) as err:
        parse_config(edited(can=can_section), source="cfg.yaml")
    line = next((p for p in err.value.problems if key in p), None)
    assert line is not None and words in line, err.value.problems


def test_per_message_timeouts_default_to_cycles_of_the_period():
    """Fact: a message is stale after timeout_cycles of its period (control-cycle frames: the control period),
    unless can.timeouts names it."""
    c = parse_config(edited(can={"timeout_cycles": 4, "timeouts": {"ClutchFb": 0.05}})).can
    codec = get_codec()
    assert c.timeout(codec.spec("MotorFb"), 1e-3) == pytest.approx(4e-3)
    assert c.timeout(codec.spec("MotorFb"), 2e-3) == pytest.approx(8e-3)
    assert c.timeout(codec.spec("ClutchFb"), 1e-3) == 0.05
    assert c.timeout(codec.spec("CtrlHeartbeat"), 1e-3) == pytest.approx(0.04)


def test_bus_kwargs_ignore_can_conf_unless_a_context_is_named(monkeypatch):
    """Fact: without config_context nothing from can.conf / CAN_* env leaks in (ignore_config=True); with it
    python-can loads that context and keys written in the YAML override it."""
    monkeypatch.setenv("CAN_INTERFACE_HILTEST", "virtual")
    monkeypatch.setenv("CAN_CHANNEL_HILTEST", "from-env")
    assert bus_kwargs(CanConfig())["ignore_config"] is True
    cfg = parse_config(edited(can={"config_context": "HILTEST"})).can
    kw = bus_kwargs(cfg)
    assert kw == {"config_context": "HILTEST"}
    with open_bus(cfg) as bus:
        assert bus.channel_info.endswith("from-env") or "from-env" in str(bus.channel_info)
    cfg = parse_config(edited(can={"config_context": "HILTEST", "channel": "mine"})).can
    assert bus_kwargs(cfg) == {"config_context": "HILTEST", "channel": "mine"}


# --- buses ------------------------------------------------------------------------------------------


def test_virtual_bus_with_dbc_filters_passes_only_the_nodes_frames():
    """Fact: open_bus sets receive filters from the node's DBC ids: the controller's bus gets MotorFb but not
    a foreign id 0x123 nor DriveCmd (sent by a third party)."""
    codec = get_codec()
    cfg = CanConfig(channel=channel())
    ctrl = codec.endpoint("Controller")
    with open_bus(cfg, receive_ids=ctrl.rx_ids) as ctrl_bus, open_bus(cfg) as plant_bus:
        plant = codec.endpoint("MotorDriver")
        plant_bus.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00"))
        plant_bus.send(codec.sender().encode(M.DriveCmd()))
        plant_bus.send(plant.encode(M.MotorFb(M.DriverState.READY, 12.0, 0.5, M.MotorFault.NONE)))
        got = recv_until(ctrl_bus, 1, timeout=0.5)
        got += drain(ctrl_bus)
        assert [m.arbitration_id for m in got] == [0x180]
        assert ctrl.check(got[0]).w_m == 12.0
    assert filters_for([0x180, 0x80]) == [{"can_id": 0x80, "can_mask": 0x7FF, "extended": False},
                                          {"can_id": 0x180, "can_mask": 0x7FF, "extended": False}]


def test_open_bus_failure_is_one_line_naming_interface_and_channel():
    """Fact: a bus that cannot open is a BusError (a HilError: one line, no traceback) naming interface:channel."""
    with pytest.raises(BusError, match=r"can bus remote:ws://127.0.0.1:1/: cannot open"):
        open_bus(CanConfig(interface="remote", channel="ws://127.0.0.1:1/"))


def test_remote_bridge_refuses_non_loopback_hosts():
    """Fact: the python-can-remote bridge only listens on loopback addresses (default of the library is 0.0.0.0)."""
    with pytest.raises(ProtocolError, match="loopback"):
        RemoteBridge(host="0.0.0.0")


def test_remote_bridge_carries_frames_between_processes():
    """Fact: with a RemoteBridge on 127.0.0.1 hosted in this process, another process (interface remote)
    exchanges E2E-protected frames with this process's in-process virtual bus, both directions;
    ``clients`` (read-only) counts the connected client."""
    ch = channel()
    codec = get_codec()
    with RemoteBridge(channel=ch) as bridge, open_bus(CanConfig(channel=ch)) as local:
        assert bridge.url.startswith("ws://127.0.0.1:")
        assert bridge.clients == 0
        with pytest.raises(AttributeError):
            bridge.clients = 1
        child = textwrap.dedent(f"""
            import sys, time
            sys.path.insert(0, {ROOT!r})
            from hil.protocol.bus import open_bus
            from hil.protocol.codec import get_codec
            from hil.protocol.messages import DriveCmd, MotorMode, ClutchMode
            from hil.settings.can import CanConfig
            ctrl = get_codec().endpoint("Controller")
            with open_bus(CanConfig(interface="remote", channel={bridge.url!r}), receive_ids=ctrl.rx_ids) as bus:
                for k in range(5):
                    bus.send(ctrl.encode(DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 0.5 * k, 0.1)))
                end = time.monotonic() + 5
                while time.monotonic() < end:
                    msg = bus.recv(0.1)
                    fb = msg and ctrl.check(msg)
                    if fb is not None and msg is not None:
                        print("got", fb.w_m, flush=True)
                        break
        """)
        proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            drivers = codec.endpoint("MotorDriver")
            frames = recv_until(local, 5, timeout=8.0)
            cmds = [drivers.check(m) for m in frames]
            assert [c.tau_m_cmd for c in cmds] == [0.0, 0.5, 1.0, 1.5, 2.0]
            assert bridge.clients == 1  # the child waits for the feedback below
            local.send(drivers.encode(M.MotorFb(M.DriverState.ENABLED, 42.0, 0.0, M.MotorFault.NONE)))
            out, err = proc.communicate(timeout=8.0)
        finally:
            proc.kill()
        assert "got 42.0" in out, err


@pytest.mark.skipif(not socketcan_available("vcan0"), reason="no SocketCAN vcan0 on this machine")
def test_socketcan_vcan0_round_trip():  # pragma: no cover - needs a kernel with vcan
    """Fact: the same factory opens socketcan vcan0 where present; frames pass between two sockets."""
    cfg = CanConfig(interface="socketcan", channel="vcan0")
    codec = get_codec()
    with open_bus(cfg) as a, open_bus(cfg, receive_ids=codec.endpoint("Controller").rx_ids) as b:
        a.send(codec.sender("MotorDriver").encode(M.MotorFb(w_m=3.0)))
        assert codec.receiver("Controller").check(recv_until(b, 1)[0]).w_m == 3.0


@pytest.mark.skipif(not tcp_listening("127.0.0.1", 29536), reason="no socketcand daemon on 127.0.0.1:29536")
def test_socketcand_client_opens():  # pragma: no cover - needs a socketcand daemon
    """Fact: the socketcand client connects to a daemon on 127.0.0.1 (IPv4)."""
    with open_bus(CanConfig(interface="socketcand", channel="vcan0")) as bus:
        assert bus is not None


def test_drain_returns_every_frame_behind_a_filtered_one():
    """A software-filtered bus: drain() must not stop at the first frame its filters drop."""
    import can

    from hil.protocol.bus import drain, filters_for

    rx = can.Bus(interface="virtual", channel="drain-filter-test")
    tx = can.Bus(interface="virtual", channel="drain-filter-test")
    try:
        rx.set_filters(filters_for([0x180]))
        for frame_id in (0x100, 0x180, 0x100, 0x180):
            tx.send(can.Message(arbitration_id=frame_id, data=b"\x00", is_extended_id=False))
        got = drain(rx)
        assert [m.arbitration_id for m in got] == [0x180, 0x180]
        assert drain(rx) == []
    finally:
        rx.shutdown()
        tx.shutdown()
