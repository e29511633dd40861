"""`hil monitor` (BusView) and `hil report` of a CAN log (telemetry_from_log) with a motor drive of another
protocol than drive.dbc's (issue 23): the CiA 402 drive's TPDO1 and the ODrive axis' frames decoded through the
profile the service uses (hil.protocol.profile.make_listener), under the lockstep bench in one process (the
frames as a CAN bus carries them), against the service's own decoding and the virtual drive's own state. And an
encoder drive (drivers.encoder_drive: an ODrive's second axis, a CiA 402 drive) read by the tools as the service
reads it: the role's decoder as a listener, its speed joined into the EncoderFb by the service's SpeedJoin."""

from __future__ import annotations

import dataclasses
import math

import can
import numpy as np
import pytest
from rigs import Rig, config, scenario

from hil.console import tui
from hil.console.replay import telemetry_from_log
from hil.console.view import BusView
from hil.protocol.busload import bus_load
from hil.protocol.codec import get_codec
from hil.protocol.fit import profile_bus_load
from hil.errors import HilError
from hil.protocol.recording import CanRecorder, read_log

RUN_30 = {"reference": {"steps": [[0.0, 30.0]]}, "duration": 3.0, "initial": {"w_m": 30.0, "w_f": 30.0}}


def _listener(rig: Rig) -> can.BusABC:
    return can.Bus(interface="virtual", channel=rig.hw_bus.channel_id)


def _feed(view: BusView, bus: can.BusABC) -> None:
    while (m := bus.recv(0)) is not None:
        view.take(m)


def _step_watching(rig: Rig, view: BusView, bus: can.BusABC, n: int) -> list[tuple]:
    """n lockstep cycles; after each service cycle (before the hardware answers) the view's MotorFb and the
    service's own latest MotorFb, both having seen the same frames."""
    out = []
    for _ in range(n):
        rig.svc.cycle()
        _feed(view, bus)
        out.append((view.latest.get("MotorFb"), rig.svc.mon.mfb))
        rig.hw.poll()
        rig.hw.advance()
    return out


@pytest.mark.parametrize("name", ["paper-viscous-cia402", "paper-viscous-odrive"])
def test_the_monitor_shows_the_profiles_motor_feedback_as_the_service_decodes_it(name):
    """Fact: a listener that heard the run from the start shows, cycle by cycle, the very MotorFb (state, w_m,
    tau_m, fault) the service decoded from the same frames (CiA 402: TPDO1 by the EDS's layout, 0x606C x
    velocity_unit, 0x6077 x the rated torque of the start's SDO answer; ODrive: its DBC, turns/s x 2 pi); the
    drive ENABLED while driving; the profile's own frames (SYNC, RPDO, heartbeats, SDO, ODrive commands) are
    neither unknown nor bad, and no E2E failure."""
    rig = Rig(config(name=name), scenario(RUN_30))
    bus = rig.spy  # on the bus since before the start: it heard the start's SDO (CiA 402's 0x6076)
    try:
        view = BusView(get_codec(), rig.cfg)
        pairs = _step_watching(rig, view, bus, 400)
        both = [(a, b) for a, b in pairs if b is not None]
        assert len(both) >= 390
        held, last = math.nan, both[-300:]
        for k, (seen, svc) in enumerate(both):
            held = svc.tau_m if svc.tau_m == svc.tau_m else held  # ODrive: a report once per Get_Torques
            if k >= len(both) - len(last):
                # the same dataclass values: state, w_m, fault, and tau_m the last report (the telemetry's)
                assert seen == dataclasses.replace(svc, tau_m=held)
        snap = view.snapshot()
        assert rig.svc.driving and snap["drives"]["motor_state"] == "ENABLED"
        assert snap["values"]["w_m"] == pytest.approx(rig.svc.mon.mfb.w_m) and abs(snap["values"]["w_m"]) > 1.0
        assert snap["values"]["tau_m"] is not None and abs(snap["values"]["tau_m"]) > 0.0
        assert snap["messages"]["MotorFb"]["ok"] >= 390 and snap["messages"]["MotorFb"]["bad"] == 0
        assert snap["bus"]["unknown_id"] == 0 and sum(snap["e2e"].values()) == 0
        # the worst case is the bus's with the drive's frames, as check-config counts it (not drive.dbc's alone)
        assert snap["bus"]["worst_case"] == pytest.approx(profile_bus_load(rig.cfg, get_codec(), type(view.profile)))
        assert snap["bus"]["worst_case"] > bus_load(get_codec(), 1e6, 1000.0).fraction
        md = snap["motor_drive"]
        assert md["protocol"] == name.rsplit("-", 1)[1] and md["error_code"] == 0 and md["restarted"] == ""
        line = next(x for x in tui.render(snap) if x.startswith("motor drive "))
        assert line.startswith(f"motor drive {md['protocol']} node 1  error 0x0")
        if name.endswith("cia402"):
            assert md["rated_torque"] == pytest.approx(rig.cfg.motor.torque_max)
            assert md["rated_source"].startswith("0x6076")
    finally:
        rig.close()


def test_a_cia402_listener_joining_a_running_drive_scales_torque_only_by_a_stated_rated_torque():
    """Fact: a listener that missed the start's SDO knows 0x6077's unit only from drivers.motor.cia402.
    rated_torque: the shipped config states it (7.2 N m, the drive's 0x6076) and the view's tau_m is then the
    service's; without it tau_m is absent (null), never a guess, while w_m and the state are still shown."""
    rig = Rig(config(name="paper-viscous-cia402"), scenario(RUN_30))
    try:
        rig.step(200)
        stated = rig.cfg
        unstated = dataclasses.replace(stated, drivers=dataclasses.replace(
            stated.drivers, motor=dataclasses.replace(stated.drivers.motor, cia402=dataclasses.replace(
                stated.drivers.motor.cia402, rated_torque=0.0))))
        assert stated.drivers.motor.cia402.rated_torque == pytest.approx(stated.motor.torque_max)
        buses = [_listener(rig), _listener(rig)]
        views = [BusView(get_codec(), stated), BusView(get_codec(), unstated)]
        for _ in range(50):
            rig.svc.cycle()
            for v, b in zip(views, buses):
                _feed(v, b)
            rig.hw.poll()
            rig.hw.advance()
        svc_fb = rig.svc.mon.mfb
        a, b = (v.snapshot() for v in views)
        assert a["values"]["tau_m"] == pytest.approx(svc_fb.tau_m) and a["values"]["w_m"] == pytest.approx(svc_fb.w_m)
        assert a["motor_drive"]["rated_source"] == "drivers.motor.cia402.rated_torque"
        assert b["values"]["tau_m"] is None and b["motor_drive"]["rated_source"] is None
        assert b["values"]["w_m"] == pytest.approx(svc_fb.w_m) and b["drives"]["motor_state"] == "ENABLED"
        for bus in buses:
            bus.shutdown()
    finally:
        rig.close()


def _replayed(tmp_path, cfg, prepare=None):
    """A 600-cycle lockstep run of ``cfg`` (``prepare(rig)`` first) logged to a CAN log, replayed by `hil report`'s
    telemetry_from_log: (its telemetry, info, the service's own telemetry, the replay's rows a, the service's
    rows b of the same cycles); no frame bad, the cycles the lockstep's, at least 550 of them matched."""
    path = str(tmp_path / "bus.blf")
    rig = Rig(cfg, scenario(RUN_30), can_log=CanRecorder(path))
    if prepare is not None:
        prepare(rig)
    try:
        rig.step(600)
    finally:
        rig.close()
    ref = rig.tel.columns_dict()
    tel, info = telemetry_from_log(path, rig.cfg)
    assert info["bad_frames"] == 0 and info["lockstep_cycles"]
    idx = {int(c): k for k, c in enumerate(ref["cycle"])}
    # (the last row left out: the exit's final frames, torque 0, close the log after the last telemetry row)
    rows = [(k, idx[int(c)]) for k, c in enumerate(tel["cycle"]) if int(c) in idx][:-1]
    assert len(rows) >= 550
    return tel, info, ref, np.array([k for k, _ in rows]), np.array([j for _, j in rows])


@pytest.mark.parametrize("name", ["paper-viscous-cia402", "paper-viscous-odrive"])
def test_report_of_a_profile_runs_can_log_rebuilds_the_services_telemetry(tmp_path, name):
    """Fact: the service's CAN log of a run with a CiA 402 / ODrive motor drive, replayed (`hil report`'s
    telemetry_from_log with that config), gives per cycle the w_m, tau_m (the profile's feedback), w_f, w_o,
    i_clutch and the sent torque of the service's own telemetry of that cycle, and motor_error 0; no frame
    counted bad (the profile's frames are its own, not unknown)."""
    tel, info, ref, a, b = _replayed(tmp_path, config(name=name))
    assert "profile_ignored" in info
    for col in ("w_m", "tau_m", "w_f", "w_o", "i_clutch"):
        assert np.allclose(tel[col][a], np.asarray(ref[col])[b], atol=1e-9), col
    assert np.abs(tel["w_m"][a]).max() > 1.0 and np.abs(tel["tau_m"][a]).max() > 0.0
    assert np.allclose(tel["tau_out"][a], np.round(np.asarray(ref["tau_out"])[b], 3), atol=1e-9)
    assert set(tel["motor_error"]) == {0.0}


@pytest.mark.parametrize("name", ["paper-viscous-cia402", "paper-viscous-odrive"])
def test_identify_rebuilds_its_rows_from_a_profile_runs_can_log(tmp_path, name):
    """Fact: `hil identify --can-log` (from_can_log with the config) of a bench run's CAN log (simulated times)
    with a CiA 402 / ODrive motor drive: one row per control period, every row's w_m and tau_m the service's own
    telemetry values (the profile's feedback); read as drive.dbc alone (no config) the log has no MotorFb: the
    one-line refusal it always gave."""
    from hil.bench.can_backend import run_can
    from hil.identify.record import RecordError, from_can_log

    cfg = config(name=name)
    path = str(tmp_path / "run.blf")
    tel, _ = run_can(cfg, scenario({**RUN_30, "duration": 0.6}), "baseline", can_log=path)
    rec = from_can_log(path, 1.0 / cfg.service.rate_hz, cfg=cfg)
    assert rec.n >= 590 and rec.dt == pytest.approx(1e-3)
    assert np.isin(rec.w_m, np.asarray(tel["w_m"])).all() and np.isin(rec.tau_m, np.asarray(tel["tau_m"])).all()
    assert np.abs(rec.w_m).max() > 1.0
    with pytest.raises(RecordError, match="no MotorFb frame"):
        from_can_log(path, 1.0 / cfg.service.rate_hz)


def test_report_of_a_cia402_log_without_the_start_needs_the_stated_rated_torque(tmp_path):
    """Fact: a CAN log of a CiA 402 run recorded without the start's SDO exchange (the recorder joined later)
    holds no 0x6076: replayed with drivers.motor.cia402.rated_torque 0 it is one line naming the key (never a
    report of nan torques); with the shipped config's stated 7.2 N m its tau_m are the service's."""
    full, cut = str(tmp_path / "full.blf"), str(tmp_path / "cut.blf")
    rig = Rig(config(name="paper-viscous-cia402"), scenario(RUN_30), can_log=CanRecorder(full))
    try:
        rig.step(300)
    finally:
        rig.close()
    with CanRecorder(cut) as rec:
        for msg in read_log(full):
            if msg.arbitration_id not in (0x581, 0x601):
                rec(msg)
    stated = rig.cfg
    unstated = dataclasses.replace(stated, drivers=dataclasses.replace(
        stated.drivers, motor=dataclasses.replace(stated.drivers.motor, cia402=dataclasses.replace(
            stated.drivers.motor.cia402, rated_torque=0.0))))
    with pytest.raises(HilError, match="drivers.motor.cia402.rated_torque is 0"):
        telemetry_from_log(cut, unstated)
    tel, _ = telemetry_from_log(cut, stated)
    ref, _ = telemetry_from_log(full, unstated)  # the full log's own 0x6076 answer
    assert np.isfinite(tel["tau_m"]).all() and np.array_equal(tel["tau_m"], ref["tau_m"])


@pytest.mark.parametrize("name", ["paper-viscous-cia402", "paper-viscous-odrive"])
def test_garbage_on_the_drives_ids_is_counted_never_raised_and_the_snapshot_stays_json(name):
    """Fact: 3000 random frames (lengths 0-8, random bytes, remote frames among them) on every id the drive's
    profile uses, fed to a listener's view: no exception, what it cannot use counted (MotorFb bad / ignored),
    and the snapshot is strict JSON (no nan: a value it could not decode is null)."""
    import json

    cfg = config(name=name)
    view = BusView(get_codec(), cfg)
    ids = sorted(view._pids | view._pknown)
    rng = np.random.default_rng(7)
    for k in range(3000):
        n = int(rng.integers(0, 9))
        msg = can.Message(arbitration_id=int(rng.choice(ids)), data=bytes(rng.integers(0, 256, n, dtype=np.uint8)),
                          is_extended_id=False, is_remote_frame=bool(k % 97 == 0) and n == 0, timestamp=k * 1e-3)
        view.take(msg)
    snap = view.snapshot()
    json.dumps(snap, allow_nan=False)
    assert sum(snap["motor_drive"]["ignored"].values()) > 0 and snap["bus"]["unknown_id"] == 0


# --- an encoder drive (drivers.encoder_drive): the tools decode it as the service does ---------------------------

ENC_CAN = {"timeouts": {"MotorFb": 0.097, "EncoderFb": 0.097}}  # a CiA 402 encoder drive's TPDO needs the SYNC
ENC_KINDS = ["odrive-2axis", "cia402-pair", "native+cia402"]


def _enc_config(kind: str):
    """The two-axis ODrive config (w_o from axis 1), a CiA 402 encoder drive on node 3 beside the CiA 402 motor
    drive (one SYNC serves both, w_f from it) or beside the native motor drive (its own SYNC, w_o from it)."""
    if kind == "odrive-2axis":
        return config(name="paper-viscous-odrive-2axis")
    motor, shaft = {"cia402-pair": ("paper-viscous-cia402", "w_f"), "native+cia402": ("paper-viscous", "w_o")}[kind]
    return config(name=motor, can=ENC_CAN, drivers={
        "encoder_drive": {"protocol": "cia402", "node_id": 3, "cia402": {"sync_cob_id": 0x0FF}},
        "speeds." + shaft: "encoder_drive"})


def _zero_the_nodes_shaft(rig: Rig) -> str:
    """The encoder node's own speed of the encoder drive's shaft sent as 0 rad/s (so a tool that showed the node's
    speed, not the drive's, could not agree with the service); returns that shaft."""
    from hil.protocol.messages import EncoderFb

    shaft = rig.cfg.drivers.encoder_drive.shaft
    node, good = rig.hw.encoder, rig.hw.encoder.feedback

    def zeroed() -> EncoderFb:
        fb = good()
        return EncoderFb(fb.encoder_status, 0.0 if shaft == "w_f" else fb.w_f, 0.0 if shaft == "w_o" else fb.w_o)

    node.feedback = zeroed
    return shaft


def _without_encoder_drive(cfg):
    return dataclasses.replace(cfg, drivers=dataclasses.replace(cfg.drivers, encoder_drive=None))


@pytest.mark.parametrize("kind", ENC_KINDS)
def test_the_monitor_shows_the_encoder_drives_speed_joined_into_the_encoderfb_as_the_service_does(kind):
    """Fact: with an encoder drive (an ODrive's second axis; a CiA 402 drive beside a CiA 402 or the native motor
    drive) and the encoder node's own speed of that shaft sent as 0 rad/s, a listener that heard the run from the
    start holds, every cycle, the very EncoderFb the service's monitor holds (the drive's speed joined in by the
    service's SpeedJoin: never the node's 0); its "encoder drive" line and JSON give the protocol, node, shaft, its
    own state (IDLE / SWITCH ON DISABLED: never enabled), no fault, a speed a fraction of a period old; its frames
    (a CiA 402 SYNC of its own too) are neither unknown nor bad; the bus's worst case counts them, as check-config."""
    from hil.protocol.encoder_drive import encoder_drive_class

    cfg = _enc_config(kind)
    rig = Rig(cfg, scenario(RUN_30))
    shaft = _zero_the_nodes_shaft(rig)
    try:
        view = BusView(get_codec(), rig.cfg)
        pairs = []
        for _ in range(400):
            rig.svc.cycle()
            _feed(view, rig.spy)
            pairs.append((view.latest.get("EncoderFb"), rig.svc.mon.efb))
            rig.hw.poll()
            rig.hw.advance()
        both = [(a, b) for a, b in pairs if b is not None]
        assert len(both) >= 390 and all(a == b for a, b in both)
        assert min(abs(getattr(b, shaft)) for _, b in both[-300:]) > 1.0  # the drive's speed, not the node's 0
        snap = view.snapshot()
        assert rig.svc.driving and snap["drives"]["encoder_status"] == "OK"
        assert snap["values"][shaft] == pytest.approx(getattr(rig.svc.mon.efb, shaft))
        ed = snap["encoder_drive"]
        protocol = "odrive" if kind == "odrive-2axis" else "cia402"
        assert (ed["protocol"], ed["node_id"], ed["shaft"], ed["fault"], ed["restarted"]) == (protocol, 3, shaft, "", "")
        assert ed["state"] == ("IDLE" if protocol == "odrive" else "SWITCH ON DISABLED") and ed["error_code"] == 0
        assert ed["w"] == pytest.approx(getattr(rig.svc.mon.efb, shaft)) and 0.0 <= ed["age"] < 1e-3
        assert ed["speeds"] >= 390 and ed["ignored"] == {}
        assert snap["bus"]["unknown_id"] == 0 and sum(snap["e2e"].values()) == 0
        assert snap["messages"]["EncoderFb"]["bad"] == 0
        cls = type(view.profile) if view.profile is not None else None
        assert snap["bus"]["worst_case"] == pytest.approx(profile_bus_load(rig.cfg, get_codec(), cls))
        extra = sum(f.length for f in encoder_drive_class(rig.cfg).frames(rig.cfg) if f.rate_hz > 0)
        assert extra > 0 and snap["bus"]["worst_case"] > profile_bus_load(_without_encoder_drive(rig.cfg), get_codec(), cls)
        line = next(x for x in tui.render(snap) if x.startswith("encoder drive "))
        assert line.startswith(f"encoder drive {protocol} node 3 {shaft}  {ed['state']}  error 0x0")
    finally:
        rig.close()


@pytest.mark.parametrize("kind", ["odrive-2axis", "cia402-pair"])
def test_a_fault_the_encoder_drive_reports_shows_in_the_monitor_as_the_service_has_it(kind):
    """Fact: an ODrive encoder axis' error (an injected drive fault: Axis_Error != 0) or a CiA 402 encoder drive's
    reboot while running (its boot-up): the service latches DRIVER_FAULT with "Encoder FAULT"; the listener's view
    has the joined EncoderFb FAULT as the service's monitor has it, the controller's DRIVER_FAULT, the cause
    "Encoder FAULT (encoder drive <protocol> node 3: <why>)" with the service's own reason for not using the speed,
    and the drive's fault (the axis error word; "restarted") in its JSON and screen line."""
    from hil.protocol.messages import MotorFault
    from hil.service.state import Fault

    faults = [] if kind == "odrive-2axis" else [{"kind": "silence", "node": "EncoderDrive", "start": 0.4,
                                                  "end": 0.405, "restart": True}]
    rig = Rig(_enc_config(kind), scenario({**RUN_30, "faults": faults}))
    try:
        view = BusView(get_codec(), rig.cfg)

        def cycle() -> None:
            rig.svc.cycle()
            _feed(view, rig.spy)
            rig.hw.poll()
            rig.hw.advance()

        for _ in range(300):
            cycle()
        assert rig.svc.driving
        if kind == "odrive-2axis":
            rig.hw.enc_drive.core._trip(MotorFault.INTERNAL, "test", rig.hw.t)
        for _ in range(400):
            cycle()
            if rig.svc.fault != Fault.NONE:
                break
        for _ in range(30):  # the CtrlHeartbeat with the latched fault
            cycle()
        assert rig.svc.fault == Fault.DRIVER_FAULT and "Encoder FAULT" in rig.svc.sm.fault_reason
        why = rig.svc.encoder_drive.fault
        assert why.startswith("axis error 0x" if kind == "odrive-2axis" else "restarted (")
        snap = view.snapshot()
        assert view.latest["EncoderFb"] == rig.svc.mon.efb and snap["drives"]["encoder_status"] == "FAULT"
        assert snap["controller"]["fault"] == "DRIVER_FAULT"
        assert f"Encoder FAULT (encoder drive {rig.svc.encoder_drive.protocol} node 3: {why})" in snap["controller"]["cause"]
        ed = snap["encoder_drive"]
        assert ed["fault"] == why
        code = rig.svc.encoder_drive.profile.error_code  # the service's telemetry column of it (encoder_drive_error)
        assert rig.col("encoder_drive_error")[-1] == float(code)
        if kind == "odrive-2axis":
            assert ed["error_code"] == rig.svc.encoder_drive.profile.axis_error == code != 0
        else:
            assert ed["restarted"] == rig.svc.encoder_drive.lost != ""
        assert f"  fault     {why}: its speed not used" in tui.render(snap)
    finally:
        rig.close()


@pytest.mark.parametrize("kind", ["odrive-2axis", "cia402-pair"])
def test_report_of_an_encoder_drive_runs_can_log_has_the_services_speeds(tmp_path, kind):
    """Fact: the service's CAN log of a run with an encoder drive, the encoder node's own speed of that shaft sent
    as 0 rad/s, replayed (`hil report`'s telemetry_from_log with that config) gives per cycle the w_f and w_o of the
    service's own telemetry of that cycle (the drive's speed, never the node's 0), no frame bad."""
    shafts = []
    tel, info, ref, a, b = _replayed(tmp_path, _enc_config(kind), lambda rig: shafts.append(_zero_the_nodes_shaft(rig)))
    shaft = shafts[0]
    assert info["encoder_drive_ignored"] == {}
    for col in ("w_m", "w_f", "w_o", "motor_error", "encoder_drive_error"):
        assert np.allclose(tel[col][a], np.asarray(ref[col])[b], atol=1e-9), col
    assert np.abs(tel[shaft][a][-300:]).min() > 1.0


@pytest.mark.parametrize("kind", ["odrive-2axis", "cia402-pair"])
def test_identify_of_an_encoder_drive_runs_can_log_records_the_services_speeds(tmp_path, kind):
    """Fact: `hil identify --can-log` (from_can_log with the config) of a bench run with an encoder drive: one row a
    period, every row's w_f and w_o the service's own telemetry values (the drive's speed joined in); the same log
    read without the encoder drive (the encoder node's EncoderFb alone) has the drive's shaft at values the service
    never controlled on."""
    from hil.bench.can_backend import run_can
    from hil.identify.record import from_can_log

    cfg = _enc_config(kind)
    shaft = cfg.drivers.encoder_drive.shaft
    path = str(tmp_path / "run.blf")
    tel, _ = run_can(cfg, scenario({**RUN_30, "duration": 0.6}), "baseline", can_log=path)
    rec = from_can_log(path, 1.0 / cfg.service.rate_hz, cfg=cfg)
    assert rec.n >= 590 and rec.dt == pytest.approx(1e-3)
    for col in ("w_m", "w_f", "w_o"):
        assert np.isin(getattr(rec, col), np.asarray(tel[col])).all(), col
    assert np.abs(getattr(rec, shaft)).max() > 1.0
    node = from_can_log(path, 1.0 / cfg.service.rate_hz, cfg=_without_encoder_drive(cfg))
    assert not np.isin(getattr(node, shaft), np.asarray(tel[shaft])).all()
