"""The operator's console: the listen-only bus, the monitor's view of the bus (hil.console.view), its text,
and `hil ctl` against the scripted fake drive (in-process virtual bus)."""

from __future__ import annotations

import threading
import time

import can
import pytest
from rigs import FakeRig, config

from hil.cli import main as hil_main
from hil.console.tui import History, render, spark
from hil.console.view import BusView
from hil.protocol import messages as M
from hil.protocol.bus import ListenOnlyBus
from hil.protocol.codec import get_codec
from hil.protocol.errors import ProtocolError
from hil.service.reference import ConstantReference, SupervisorReference


def test_listen_only_bus_cannot_send():
    """Fact: the monitor's bus refuses every send (ProtocolError) and puts nothing on the bus, while it receives
    what others send; it offers no other way to send (no send_periodic, no access to the wrapped bus's send)."""
    ch = f"lo-{time.monotonic_ns()}"
    other = can.Bus(interface="virtual", channel=ch)
    lo = ListenOnlyBus(can.Bus(interface="virtual", channel=ch))
    try:
        frame = get_codec().encode(M.SupervisorRef(M.SupervisorRequest.STOP, 0.0))
        with pytest.raises(ProtocolError, match="listen-only"):
            lo.send(frame)
        assert other.recv(0.05) is None
        assert not hasattr(lo, "send_periodic") and not hasattr(lo, "_send")
        other.send(frame)
        assert lo.recv(1.0).arbitration_id == frame.arbitration_id
    finally:
        lo.shutdown()
        other.shutdown()


def _view_of(r: FakeRig, cfg) -> tuple[BusView, can.BusABC]:
    listener = can.Bus(interface="virtual", channel=r.bus.channel_id)
    return BusView(get_codec(), cfg), listener


def _feed(view: BusView, bus: can.BusABC) -> None:
    while (m := bus.recv(0)) is not None:
        view.take(m)


def test_view_shows_the_controllers_state_speeds_reference_and_timing():
    """Fact: a BusView fed with every frame of a running service shows its state (RUNNING), the drivers'
    states, the same w_m, w_f, w_o as the service's telemetry of the last cycle, w_ref and the error e = w_ref -
    w_o, the torque sent and delivered, the supervisor mode (IGNORED: a constant reference) and no E2E failure."""
    cfg = config()
    r = FakeRig(cfg, ConstantReference(25.0))
    view, listener = _view_of(r, cfg)
    try:
        r.to_running()
        for k in range(150):
            r.step(1, w_m=10.0 + 0.01 * k, w_f=20.0, i_clutch=0.4)
            _feed(view, listener)
        snap = view.snapshot()
        c, v = snap["controller"], snap["values"]
        assert c["state"] == "RUNNING" and c["fault"] == "NONE" and c["cause"] == ""
        assert c["supervisor_mode"] == "IGNORED" and c["strategy_status"] == "LAW"
        assert snap["drives"]["motor_state"] == "ENABLED" and snap["drives"]["encoder_status"] == "OK"
        for name in ("w_m", "w_f", "w_o"):
            assert v[name] == pytest.approx(r.col(name)[-1], abs=0.02)  # one LSB of the frame
        assert v["w_ref"] == 25.0 and v["e"] == pytest.approx(25.0 - v["w_o"])
        assert v["tau_cmd"] == pytest.approx(r.fake.cmds[-1].tau_m_cmd) and v["i_clutch"] == pytest.approx(0.4)
        assert v["coupling"] is not None and v["coupling"] > 0  # the viscous law at 0.4 A
        assert sum(snap["e2e"].values()) == 0
        assert snap["messages"]["MotorFb"]["ok"] >= 150 and snap["messages"]["SupervisorRef"]["age"] is None
        assert snap["cycle"] == r.fake.cycle - 1 and snap["at_sync"]["cycle"] == r.col("cycle")[-1]
        assert snap["at_sync"]["w_o"] == pytest.approx(r.col("w_o")[-1], abs=0.02)  # the same cycle's frame
    finally:
        listener.shutdown()
        r.close()


def test_view_counts_bad_frames_by_kind_and_shows_a_fault_cause():
    """Fact: a MotorFb with a wrong CRC and a repeated SupervisorRef counter are counted by kind (crc,
    counter_repeat) and never shown; a motor driver FAULT latched by the controller shows as DRIVER_FAULT with
    the cause the bus carries (MotorDriver FAULT (OVERCURRENT))."""
    cfg = config()
    r = FakeRig(cfg, ConstantReference(10.0))
    view, listener = _view_of(r, cfg)
    sup = r.fake.codec.endpoint("Supervisor").sender
    try:
        r.to_running()
        r.step(3)
        _feed(view, listener)
        w_before = view.snapshot()["values"]["w_m"]
        r.step(1, w_m=400.0, bad_crc=("MotorFb",))
        f = sup.encode(M.SupervisorRef(M.SupervisorRequest.NONE, 0.0), counter=5)
        r.fake.bus.send(f)
        r.fake.bus.send(f)
        _feed(view, listener)
        snap = view.snapshot()
        assert snap["e2e"]["crc"] == 1 and snap["e2e"]["counter_repeat"] == 1
        assert snap["values"]["w_m"] == w_before
        r.fake.motor_fault(M.MotorFault.OVERCURRENT)
        r.step(5)
        _feed(view, listener)
        c = view.snapshot()["controller"]
        assert c["fault"] == "DRIVER_FAULT" and "MotorDriver FAULT (OVERCURRENT)" in c["cause"]
    finally:
        listener.shutdown()
        r.close()


def test_render_gives_the_screen_and_sparklines():
    """Fact: the monitor's text has the state line, the speeds, one line per DBC message and the bus load, each
    line within the width; a sparkline maps the range onto the 8 block heights (min lowest, max highest)."""
    assert spark([0.0, 1.0, 0.5, None], 0.0, 1.0) == "▁█▅ "
    cfg = config()
    r = FakeRig(cfg, ConstantReference(10.0))
    view, listener = _view_of(r, cfg)
    try:
        r.to_running()
        r.step(50, w_m=5.0, w_f=5.0)
        _feed(view, listener)
        hist = History(20)
        snap = view.snapshot()
        hist.add(snap)
        lines = render(snap, hist, "virtual:test", width=100)
        text = "\n".join(lines)
        assert all(len(ln) <= 100 for ln in lines)
        assert "controller  RUNNING" in text and "w_ref   10.00" in text and "CtrlTiming" in text
        assert sum(1 for ln in lines if ln.split() and ln.split()[0] in get_codec().messages) == len(get_codec().messages)
    finally:
        listener.shutdown()
        r.close()


def _lockstep_frames(view: BusView, speedup: float, cycles: int = 400) -> int:
    """The frames of ``cycles`` lockstep cycles (MotorFb, EncoderFb, ClutchFb every 10th, Sync), stamped as a
    controller at ``speedup`` x real time puts them on the bus (1 ms cycles in 1 / speedup ms of wall time);
    the stuffed bits of one cycle's frames, as the view counts them."""
    from hil.protocol.busload import frame_bits

    ep = get_codec().endpoint("MotorDriver", "ClutchDriver", "Encoder", "TimeMaster")
    S = M.DriverState
    bits = 0
    for k in range(cycles):
        payloads = [M.MotorFb(S.ENABLED, 10.0, 0.1, M.MotorFault.NONE), M.EncoderFb(M.EncoderStatus.OK, 10.0, 10.0)]
        payloads += [M.ClutchFb(S.ENABLED, 0.5, M.ClutchFault.NONE)] if k % 10 == 0 else []
        for payload in [*payloads, M.Sync(k)]:
            msg = ep.encode(payload)
            msg.timestamp = 100.0 + k * 1e-3 / speedup
            view.take(msg)
            bits += frame_bits(len(msg.data), msg.is_extended_id)
    return bits / cycles


@pytest.mark.parametrize("speedup", [4.0, 1.0])
def test_the_bus_load_of_a_lockstep_run_is_per_second_of_the_controllers_time(speedup):
    """Fact: frames of a lockstep controller at 4x real time load the bus per wall second 4x what they load it per
    second of the controller's own time (the Syncs' cycles over their timestamps): the view gives time_rate 4 and
    load_controller = the cycle's bits x rate_hz / bitrate (not the > 100 % of a faster run per wall second), and
    the screen shows that figure, says it is per second of the controller's time and states the speed-up; at real
    time both figures are one and the screen shows the plain load."""
    cfg = config()
    view = BusView(get_codec(), cfg, window=1.0)
    per_cycle = _lockstep_frames(view, speedup)
    bus = view.snapshot()["bus"]
    want = per_cycle * cfg.service.rate_hz / cfg.can.bitrate
    assert bus["time_rate"] == pytest.approx(speedup, rel=1e-9)
    assert bus["load_controller"] == pytest.approx(want, rel=0.01)  # 400 cycles' frames over 399 intervals
    assert bus["load"] == pytest.approx(speedup * want, rel=0.01)
    text = "\n".join(render(view.snapshot(), None, "virtual:test", width=100))
    if speedup == 1.0:
        assert f"bus         load {100 * bus['load']:.1f} % (DBC worst case" in text and "real time" not in text
    else:
        assert f"load {100 * bus['load_controller']:.1f} % per second of the controller's time" in text
        assert f"the controller at 4.00x real time: {100 * bus['load']:.1f} % and" in text
        assert "(rate: frames per controller second)" in text
        mfb = next(ln for ln in text.splitlines() if ln.startswith("MotorFb "))
        assert abs(float(mfb.split()[3]) - 1000.0) <= 10.0  # the DBC's 1 kHz (400 frames over 399 ms), not 4000


def _run_on_rig(command: str, args: list[str], r: FakeRig, cycles_per_s: float = 1000.0,
                limit: float = 10.0) -> int:
    """`hil COMMAND ARGS` in a thread on the rig's channel while the rig steps at about ``cycles_per_s``."""
    out: list[int] = []
    th = threading.Thread(target=lambda: out.append(hil_main([command, "--interface", "virtual", "--channel",
                                                               r.bus.channel_id, *args])), daemon=True)
    th.start()
    t_end = time.monotonic() + limit
    next_t = time.monotonic()
    while th.is_alive() and time.monotonic() < t_end:
        r.step(1)
        next_t += 1.0 / cycles_per_s
        time.sleep(max(0.0, next_t - time.monotonic()))
    th.join(1.0)
    assert out, f"hil {command} did not finish"
    return out[0]


def _ctl(args: list[str], r: FakeRig) -> int:
    return _run_on_rig("ctl", args, r)


def test_ctl_refuses_what_the_controller_would_not_do_safely(capsys):
    """Fact: `hil ctl` first reads the controller's CtrlTiming: to a controller without --supervisor it sends
    nothing (exit 1, one line: it ignores SupervisorRef); a one-shot RUN to a watched controller is refused
    (exit 2, one line: it would stop after the supervisor timeout), and nothing was sent either time."""
    r = FakeRig(config(), ConstantReference(10.0))
    try:
        r.step(30)
        assert _ctl(["--speed", "40"], r) == 1
        assert "ignores SupervisorRef" in capsys.readouterr().err
    finally:
        r.close()
    r = FakeRig(config(), SupervisorReference())
    try:
        r.step(30)
        assert _ctl(["--speed", "40"], r) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "watches its supervisor" in err[0] and "--keep" in err[0]
        assert r.svc.state == M.ControllerState.READY and r.svc.mon.w_supervisor.heard is False
    finally:
        r.close()


def test_ctl_as_the_supervisor_keeps_a_watched_controller_running_then_stops_it(capsys):
    """Fact: `hil ctl --speed 12 --keep --duration 0.4` keeps a watched controller RUNNING on w_ref 12 rad/s
    with correct E2E (no refused frame) and ends with STOP: the drive ramps to zero and is READY, no fault.
    (can.timeouts.SupervisorRef 0.5 s here: a shared CI machine stalls a thread for 100-400 ms.)"""
    cfg = config(can={"timeouts": {"SupervisorRef": 0.5}})
    r = FakeRig(cfg, SupervisorReference())
    try:
        r.step(30)
        assert _ctl(["--speed", "12", "--keep", "--duration", "0.4"], r) == 0
        r.step(20)
        w_ref = r.col("w_ref")
        state = r.col("state")
        assert (state == float(M.ControllerState.RUNNING)).sum() > 100
        assert set(w_ref[state == float(M.ControllerState.RUNNING)]) == {12.0}
        assert r.svc.state == M.ControllerState.READY and r.svc.fault == M.ControllerFault.NONE
        assert r.svc.rx.stats("SupervisorRef").failures == 0 and r.svc.rx.stats("SupervisorRef").ok >= 30
        assert "then STOP" in capsys.readouterr().out
    finally:
        r.close()


def test_ctl_one_shot_to_a_hold_controller_and_bad_arguments(capsys):
    """Fact: with --supervisor hold a one-shot `hil ctl --speed 9` runs the drive at 9 rad/s and says so
    (exit 0); `hil ctl STOP` stops it; bad arguments are one line, exit 2 (RUN without --speed, a speed outside
    the frame's range, --speed with STOP)."""
    r = FakeRig(config(), SupervisorReference(hold=True))
    try:
        r.step(30)
        assert _ctl(["--speed", "9"], r) == 0
        assert "controller RUNNING, w_ref 9.00 rad/s" in capsys.readouterr().out
        r.step(200)
        assert r.svc.driving and r.col("w_ref")[-1] == 9.0
        assert _ctl(["STOP"], r) == 0
        assert r.svc.state == M.ControllerState.READY
    finally:
        r.close()
    for argv, msg in ((["ctl", "RUN"], "RUN needs --speed"), (["ctl", "--speed", "900"], "range"),
                      (["ctl", "STOP", "--speed", "3"], "--speed goes with RUN"),
                      (["ctl", "--speed", "nan"], "finite")):
        assert hil_main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


def test_monitor_arguments_are_one_line_errors(capsys):
    """Fact: `hil monitor` without a terminal and without --once, --json without --once, or a bad --window is
    one line and exit 2 (a script gets a clear answer, never a curses traceback)."""
    for argv, msg in ((["monitor"], "needs a terminal"), (["monitor", "--json"], "--json needs --once"),
                      (["monitor", "--once", "--window", "0"], "--window 0")):
        assert hil_main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


def _monitor(args: list[str], r: FakeRig) -> int:
    return _run_on_rig("monitor", args, r)


def test_monitor_once_records_what_it_saw_and_never_sends(tmp_path, capsys):
    """Fact: `hil monitor --once --json --record view.jsonl` prints the snapshot it keeps (one JSON line, the same
    state); `--record bus.log` keeps every frame it received (candump format, decodable through the DBC); on a
    quiet channel a bystander receives nothing while the monitor runs (it never sends), and it exits 1 with one
    line (nothing heard)."""
    import json

    from hil.protocol.recording import decode_log

    r = FakeRig(config(), ConstantReference(10.0))
    try:
        r.to_running()
        jl, log = tmp_path / "view.jsonl", tmp_path / "bus.log"
        assert _monitor(["--once", "--json", "--window", "0.3", "--record", str(jl)], r) == 0
        shown = json.loads(capsys.readouterr().out)
        kept = [json.loads(ln) for ln in jl.read_text().splitlines()]
        assert len(kept) == 1 and kept[0]["controller"] == shown["controller"] and shown["controller"]["state"] == "RUNNING"
        assert _monitor(["--once", "--window", "0.3", "--record", str(log)], r) == 0
        frames = list(decode_log(str(log)))
        assert len(frames) > 100 and all(f.payload is not None for f in frames)
        assert {"MotorFb", "DriveCmd", "CtrlDiag"} <= {f.name for f in frames}
    finally:
        r.close()
    ch = f"quiet-{time.monotonic_ns()}"
    bystander = can.Bus(interface="virtual", channel=ch)
    try:
        assert hil_main(["monitor", "--interface", "virtual", "--channel", ch, "--once", "--window", "0.2"]) == 1
        assert bystander.recv(0.1) is None
        assert "no frame heard" in capsys.readouterr().err
    finally:
        bystander.shutdown()
