"""The service's parts on their own: wall clock, timing statistics, state machine, settings, sd_notify,
telemetry sinks, reference sources."""

from __future__ import annotations

import logging
import math
import os
import socket

import numpy as np
import pytest
from conftest import edited
from rigs import scenario

from hil.analysis.telemetry import CONTRACT_COLUMNS, read_csv
from hil.config import parse_config
from hil.errors import ConfigError
from hil.clock import GcPause, WallClock, setup_realtime
from hil.service.notify import Notifier
from hil.service.reference import ConstantReference, ScenarioReference
from hil.service.state import Fault, State, StateMachine
from hil.service.telemetry import COLUMNS, CsvTelemetry, MemoryTelemetry
from hil.clock import exact_time_divisor
from hil.service.timing import CycleTimes


class FakeTime:
    """A monotonic clock in ns that only moves when slept on (or pushed)."""

    def __init__(self):
        self.ns = 1_000_000_000
        self.slept = []

    def now(self) -> int:
        return self.ns

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.ns += int(round(s * 1e9))


# --- wall clock ---------------------------------------------------------------------------------------


def test_wall_clock_absolute_deadlines_without_drift():
    """Fact: WallClock sleeps to absolute deadlines t0 + k period: work inside a cycle does not shift later
    deadlines (no drift), and an on-time wake-up has zero lateness."""
    ft = FakeTime()
    clk = WallClock(1e-3, now=ft.now, sleep=ft.sleep)
    clk.start()
    t0 = ft.ns
    for k in range(5):
        tick = clk.wait()
        assert tick.cycle == k and tick.late == 0.0 and tick.overruns == 0
        assert ft.ns == t0 + k * 1_000_000
        ft.ns += 300_000  # 0.3 ms of work
    assert ft.slept == pytest.approx([0.7e-3] * 4)  # cycle 0 starts at t0: no sleep


def test_wall_clock_overrun_counts_ceil_and_skips_ahead():
    """Fact: a wake-up 2.5 periods late counts ceil(2.5) = 3 overruns and the next deadline is the next one in
    the future (skip-ahead, no burst of catch-up cycles)."""
    ft = FakeTime()
    clk = WallClock(1e-3, now=ft.now, sleep=ft.sleep)
    clk.start()
    t0 = ft.ns
    clk.wait()  # cycle 0
    ft.ns = t0 + 1_000_000 + 2_500_000  # cycle 1's deadline missed by 2.5 periods
    tick = clk.wait()
    assert tick.cycle == 1 and tick.late == pytest.approx(2.5e-3) and tick.overruns == 3
    tick = clk.wait()
    assert tick.cycle == 5 and ft.ns == t0 + 5_000_000 and tick.overruns == 3


def test_wall_clock_spin_tail_polls_to_the_deadline():
    """Fact: with a busy-wait tail the clock sleeps only to deadline - spin, then polls the clock until the
    deadline itself; the wake-up is never early."""
    ft = FakeTime()

    def polled_now():  # every poll of the clock takes 10 us
        ft.ns += 10_000
        return ft.ns

    clk = WallClock(1e-3, now=polled_now, sleep=ft.sleep, spin=100e-6)
    clk.start()
    t0 = ft.ns
    for k in range(1, 4):
        tick = clk.wait()
        assert ft.ns >= t0 + (tick.cycle) * 1_000_000 and tick.late < 20e-6
    assert all(s <= 0.91e-3 for s in ft.slept)


def test_setup_realtime_never_raises():
    """Fact: setup_realtime returns one line per setting it could not apply and never raises (a bad CPU here)."""
    problems = setup_realtime(priority=0, cpu=10_000, lock_memory=False, timer_slack_ns=1)
    assert isinstance(problems, list)
    assert any("realtime.cpu = 10000" in p for p in problems)
    os.sched_setaffinity(0, os.sched_getaffinity(0))


def test_gc_pause_freezes_and_restores():
    """Fact: inside GcPause the collector is disabled; after it the previous setting is back."""
    import gc

    was = gc.isenabled()
    with GcPause():
        assert not gc.isenabled()
    assert gc.isenabled() == was


# --- timing statistics --------------------------------------------------------------------------------


def test_cycle_times_summary_and_ring_buffer():
    """Fact: CycleTimes gives median / p99 / max per phase and for read+update+write; with more samples than
    its capacity it summarises the last `capacity` ones."""
    ct = CycleTimes(capacity=1000)
    for k in range(1500):
        ct.record(1e-6 * (k % 100), 2e-6, 3e-6, 1e-5 if k < 500 else 2e-5)
    s = ct.summary()
    assert s["late"].max == pytest.approx(2e-5) and s["late"].median == pytest.approx(2e-5)
    assert s["read"].n == 1000 and s["read"].max == pytest.approx(99e-6)
    assert s["cycle"].median == pytest.approx(np.median([1e-6 * (k % 100) + 5e-6 for k in range(500, 1500)]))
    assert ct.summary(last=10)["read"].n == 10
    assert "overruns 7" in ct.report(7)


def test_service_time_by_division_is_round_12_bit_for_bit():
    """Fact: the service's time of a cycle, cycle / R over the cycles exact_time_divisor gives, is the
    round(cycle * period, 12) it replaces bit for bit (1 kHz: every 7th cycle up to the bound and the last
    ones before it), and a period with no such R (1/3000 s: no 12-digit decimal) keeps round()."""
    R, end = exact_time_divisor(0.001)
    assert (R, end) == (1000, 2_048_000)
    cycles = [*range(0, end, 7), *range(end - 2000, end)]
    assert all((c / R).hex() == round(c * 0.001, 12).hex() for c in cycles)
    R2, end2 = exact_time_divisor(0.0005)
    assert all(c / R2 == round(c * 0.0005, 12) for c in range(0, end2, 997))
    assert exact_time_divisor(1.0 / 3000) == (0, 0) and exact_time_divisor(0.0) == (0, 0)


# --- state machine ------------------------------------------------------------------------------------


def test_state_machine_path_latch_and_reset(caplog):
    """Fact: INIT -> READY -> RUNNING -> FAULT -> SAFE_STOP, one log line per transition with its reason; the
    first fault wins until reset; a reset is refused while the cause is present and returns to INIT after."""
    caplog.set_level(logging.INFO, logger="hil.service")
    sm = StateMachine()
    assert not sm.run()  # not READY yet
    sm.drivers_ready()
    assert sm.run()
    assert sm.trip(Fault.OVERSPEED, "w_m 600")
    assert not sm.trip(Fault.WILLIS, "later")
    assert sm.fault == Fault.OVERSPEED and sm.fault_reason == "w_m 600"
    sm.stopped_safely()
    assert sm.state == State.SAFE_STOP
    assert not sm.reset("w_m still high") and sm.state == State.SAFE_STOP
    assert sm.reset(None) and sm.state == State.INIT and sm.fault == Fault.NONE
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("state ")]
    assert lines == ["state INIT -> READY: every driver heard from", "state READY -> RUNNING: run requested",
                     "state RUNNING -> FAULT: OVERSPEED: w_m 600",
                     "state FAULT -> SAFE_STOP: torque at zero, clutch in its safe state",
                     "state SAFE_STOP -> INIT: reset: cause gone"]
    assert any("reset refused in SAFE_STOP: w_m still high" in r.getMessage() for r in caplog.records)


# --- settings -----------------------------------------------------------------------------------------


def test_service_defaults():
    """Fact: without a service: section: 1 kHz wall clock, enable auto, the documented watchdog defaults."""
    data = edited()
    data.pop("service", None)
    sc = parse_config(data).service
    assert (sc.rate_hz, sc.clock, sc.enable, sc.torque_ramp) == (1000.0, "wall", "auto", 0.002)
    wd = sc.watchdog
    assert (wd.stale_timeout, wd.e2e_errors, wd.e2e_window_s, wd.overspeed, wd.willis_cycles) == (0.08, 5, 0.1, 1.05, 5)
    assert (wd.lost_time, wd.enable_timeout, wd.reset_timeout, wd.lockstep_timeout) == (0.095, 0.1, 0.1, 0.5)
    assert (wd.ready_timeout, wd.time_master_timeout) == (2.0, 10.0)
    # unset, it is never shorter than the limits it follows: a config valid before the key stays valid
    longer = parse_config(edited(service={"watchdog": {"ready_timeout": 30.0}})).service.watchdog
    assert longer.time_master_timeout == 30.0
    assert sc.realtime.timer_slack_ns == 1 and sc.realtime.priority == 0


@pytest.mark.parametrize("service, key, words", [
    ({"rate_hz": -5}, "service.rate_hz", "must be > 0"),
    ({"clock": "sundial"}, "service.clock", "must be one of wall, lockstep"),
    ({"watchdog": {"stale_cycles": 0}}, "service.watchdog.stale_cycles", "must be > 0"),
    ({"watchdog": {"stale_timeout": 0.0005}}, "service.watchdog.stale_timeout", "at least one control period"),
    ({"watchdog": {"e2e_window_s": 0}}, "service.watchdog.e2e_window_s", "must be > 0"),
    ({"watchdog": {"lost_time": 0.001}}, "service.watchdog.lost_time", "two control periods"),
    ({"realtime": {"priority": 120}}, "service.realtime.priority", "<= 99"),
    ({"safe_stop": {"torque_ramp": -1}}, "service.safe_stop.torque_ramp", ">= 0"),
    ({"flush_every": 0}, "service.flush_every", "must be > 0"),
    ({"realtime": {"spin_us": 600}}, "service.realtime.spin_us", "half the control period"),
    ({"watchdog": {"nope": 1}}, "service.watchdog.nope", "unknown key"),
    ({"watchdog": {"time_master_timeout": 1.0}}, "service.watchdog.time_master_timeout",
     "at least ready_timeout and lockstep_timeout (2 s)"),
    ({"watchdog": {"time_master_timeout": 4000}}, "service.watchdog.time_master_timeout", "<= 3600"),
])
def test_service_settings_errors_name_key_value_rule(service, key, words):
    """Fact: every bad service: value is one problem line naming the key, the value and the rule."""
    with pytest.raises(ConfigError) as exc:
        parse_config(edited(service=service), source="c.yaml")
    lines = exc.value.problems
    assert len(lines) == 1
    assert lines[0].startswith(f"c.yaml: {key}") and words in lines[0]


# --- sd_notify ----------------------------------------------------------------------------------------


def test_notifier_without_systemd_does_nothing():
    """Fact: without $NOTIFY_SOCKET every notification is a no-op (the service runs the same by hand)."""
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval is None
    assert n.ready("x") is False and n.watchdog() is False


def test_notifier_speaks_the_sd_notify_datagram_protocol(tmp_path):
    """Fact: with $NOTIFY_SOCKET (a path or an @abstract name) READY=1 / WATCHDOG=1 / STOPPING=1 arrive as
    datagrams; the watchdog interval is half of $WATCHDOG_USEC."""
    for addr in (str(tmp_path / "notify.sock"), f"@hil-test-{os.getpid()}"):
        srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        srv.bind(addr if addr[0] != "@" else "\0" + addr[1:])
        srv.settimeout(1.0)
        try:
            n = Notifier({"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "200000"})
            assert n.watchdog_interval == pytest.approx(0.1)
            n.ready("bus up")
            n.watchdog()
            n.stopping()
            got = [srv.recv(256).decode() for _ in range(3)]
            assert got == ["READY=1\nSTATUS=bus up", "WATCHDOG=1", "STOPPING=1"]
            n.close()
        finally:
            srv.close()
    assert Notifier({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"}).watchdog_interval is None


# --- telemetry ----------------------------------------------------------------------------------------


def test_csv_telemetry_streams_with_bounded_buffer(tmp_path):
    """Fact: CsvTelemetry writes the header at open, keeps at most flush_rows formatted rows in memory, and on
    close every row is in the file (contract columns first, readable by read_csv)."""
    path = str(tmp_path / "t.csv")
    sink = CsvTelemetry(path, flush_rows=10)
    sink.open(COLUMNS)
    for k in range(25):
        sink.row(tuple([k * 1e-3] + [float(k)] * (len(COLUMNS) - 1)))
        assert len(sink._pending) < 10
    with open(path) as fh:
        assert len(fh.read().splitlines()) == 1 + 20  # two flushes so far
    sink.close()
    tel = read_csv(path)
    assert list(tel)[:len(CONTRACT_COLUMNS)] == list(CONTRACT_COLUMNS)
    assert len(tel["t"]) == 25 and tel["w_m"][-1] == 24.0


def test_memory_telemetry_columns():
    """Fact: MemoryTelemetry returns one array per column with every row, across its block boundary."""
    sink = MemoryTelemetry(block=4)
    sink.open(("t", "x"))
    for k in range(10):
        sink.row((k * 1e-3, 2.0 * k))
    cols = sink.columns_dict()
    assert len(cols["t"]) == 10 and cols["x"][9] == 18.0


# --- references ---------------------------------------------------------------------------------------


def test_scenario_reference_matches_the_signal_with_preview_and_rate():
    """Fact: the block-evaluated scenario reference equals the scenario's SIGNAL at t = k dt across block
    boundaries, its rate is the forward difference, its preview the next H samples; load comes too."""
    scn = scenario({"reference": {"sine": {"amplitude": 10.0, "frequency_hz": 2.0, "offset": 5.0}},
                    "load": {"table": [[0.0, 0.0], [1.0, 1.0]]}, "duration": 3.0})
    ref = ScenarioReference(scn)
    ref.prepare(1e-3, 7)
    for k in (0, 1, 999, 1000, 1001, 2500):
        t = k * 1e-3
        r = ref.at(k, t)
        assert r.w == pytest.approx(scn.reference(t))
        assert r.dw == pytest.approx((scn.reference(t + 1e-3) - scn.reference(t)) / 1e-3)
        assert np.allclose(r.preview, scn.reference(np.round((k + 1 + np.arange(7)) * 1e-3, 12)))
        assert ref.load(k) == pytest.approx(scn.load(t))
    assert ref.duration == 3.0


def test_constant_reference():
    """Fact: --speed W holds w = W with zero rate and a flat preview; a non-finite speed is refused."""
    ref = ConstantReference(12.5)
    ref.prepare(1e-3, 3)
    r = ref.at(10, 0.01)
    assert (r.w, r.dw, list(r.preview)) == (12.5, 0.0, [12.5] * 3)
    assert math.isnan(ref.load(0))
    with pytest.raises(ValueError):
        ConstantReference(math.nan)


def test_measured_terms_follow_the_model_from_measured_speeds():
    """Fact: the telemetry's physics columns are model.md's terms at the measured speeds: E the kinetic
    energy, P_load = T_L w_o with w_o by Willis, P_fw -> -J_f w_f dw_f/dt once the derivative filter has
    settled on a constant flywheel deceleration; a stuck friction clutch carries the rigid-body torque,
    never more than its capacity at the measured current."""
    from hil.model import Params, equations as eq
    from hil.service.telemetry import MeasuredTerms

    cfg = parse_config(edited("paper-viscous"), source="paper-viscous.yaml")
    p = Params.from_config(cfg)
    dt, tau = 1e-3, 0.01
    terms = MeasuredTerms(p, "viscous", 1.0, dt, tau)
    dwf = -20.0  # rad/s^2: the flywheel gives energy away
    for k in range(200):  # 20 filter time constants
        w_m, w_f = 100.0, 80.0 + dwf * k * dt
        T_c, E, P_motor, P_load, P_clutch, P_fw = terms.of(w_m, w_f, 0.5, 1.0, p.a * (w_f - w_m), 0.3)
    assert E == pytest.approx(eq.kinetic_energy(p, w_m, w_f), rel=1e-12)
    assert P_load == pytest.approx(0.3 * (p.a * w_m + p.b * w_f), rel=1e-12)
    assert P_motor == pytest.approx(0.5 * w_m)
    assert P_fw == pytest.approx(-p.J_f * w_f * dwf, rel=1e-6)
    fr = parse_config(edited("friction-plate"), source="friction-plate.yaml")
    pf = Params.from_config(fr)
    stuck = MeasuredTerms(pf, "friction", 1.0, dt, tau)
    cap = eq.clutch_capacity(pf, eq.FLOAT, 0.2)
    T_low = stuck.clutch_torque(pf.i_max, 0.0, 50.0, 50.0, 0.5, 0.1)
    _, T_stick = eq.locked(pf, eq.FLOAT, 50.0, 50.0, 0.5, 0.1)
    assert T_low == pytest.approx(T_stick)
    assert abs(stuck.clutch_torque(0.2, 0.0, 50.0, 50.0, 5.0, 20.0)) == pytest.approx(cap)
    assert math.isnan(stuck.clutch_torque(float("nan"), 0.0, 50.0, 50.0, 0.5, 0.1))


def test_one_stop_flag_for_the_service_and_the_virtual_hardware():
    """Fact: the service's loops and the virtual hardware's loops share one StopFlag: set once (the first
    reason stays), seen by bool(), and a wait returns as soon as another thread (or a signal handler)
    sets it, or after its timeout unset."""
    import threading
    import time as _time

    from firmware_sim import runtime
    from hil.service.loops import StopFlag

    assert runtime.StopFlag is StopFlag
    flag = StopFlag()
    t0 = _time.monotonic()
    assert flag.wait(0.02) is False and _time.monotonic() - t0 >= 0.02 and not flag
    threading.Timer(0.05, flag.set, args=("SIGTERM",)).start()
    assert flag.wait(5.0) is True and _time.monotonic() - t0 < 4.0
    flag.set("later")
    assert flag and flag.reason == "SIGTERM"


def test_telemetry_row_by_column_name():
    """Fact: every telemetry column is built by its name (telemetry.ROW), in the layout's order whatever the
    order of the rules: each of the cycle's values lands in the column of its name; the physics columns
    come from the measured values (the slip by Willis, T_c, E, the powers); the caller's extra columns
    follow; a layout with a column without a rule (or a rule without a column) is refused when built."""
    from hil.control.types import Feedback
    from hil.errors import HilError
    from hil.model import Params
    from hil.protocol.messages import DriverState, EncoderStatus
    from hil.service.monitor import Health
    from hil.service.telemetry import CycleRecorder, MeasuredTerms, _row_builder

    cfg = parse_config(edited())
    p = Params.from_config(cfg)
    sink = MemoryTelemetry()
    rec = CycleRecorder(sink, MeasuredTerms(p, "viscous", 1.0, 1e-3, 0.01), ("x_extra",), lambda: (7.0,))
    rec.open()
    fb = Feedback(10.0, 20.0, 15.0, 0.5, 0.001, 0.002, 0.002, 0.003, 1.25)
    h = Health(42, "", "", "", "", False, "", DriverState.ENABLED, None, EncoderStatus.OK, (), 10.0, 1, 2, 3, 41, 40,
               6)
    rec.record(0.042, 42, 16.0, 0.2, (3.0, 4.0, 0.3, 1.0, 0.0001), fb, h, 2.5, 0.75, State.RUNNING, Fault.NONE,
               0.0002, 1e-5, 2e-5, 3e-5, 9)
    row = {k: float(v[0]) for k, v in sink.columns_dict().items()}
    expect = {"t": 0.042, "w_ref": 16.0, "w_m": 10.0, "w_f": 20.0, "w_o": 15.0, "tau_cmd": 3.0, "tau_m": 1.25,
              "c_cmd": 4.0, "i_cmd": 0.75, "i_clutch": 0.5, "T_L": 0.2, "e": 1.0, "slip": p.a * 10.0, "T_hat": 0.3,
              "tau_out": 2.5, "status": 1.0, "solve_time": 0.0001, "state": float(State.RUNNING),
              "fault": float(Fault.NONE), "motor_state": float(DriverState.ENABLED),
              "encoder_status": float(EncoderStatus.OK), "age_motor": 1.0, "age_encoder": 2.0, "age_clutch": 3.0,
              "e2e_failures": 6.0, "cycle": 42.0, "late": 0.0002, "t_read": 1e-5, "t_update": 2e-5, "t_write": 3e-5,
              "overruns": 9.0, "x_extra": 7.0, "P_motor": 1.25 * 10.0, "P_load": 0.2 * (p.a * 10.0 + p.b * 20.0)}
    for name, value in expect.items():
        assert row[name] == pytest.approx(value), name
    assert math.isnan(row["clutch_state"]) and sink.columns == COLUMNS + ("x_extra",)
    assert row["E"] == pytest.approx(0.5 * (p.J_m * 100 + p.J_f * 400 + p.J_o * (p.a * 10.0 + p.b * 20.0) ** 2))
    assert row["P_clutch"] == pytest.approx(row["T_c"] * row["slip"])
    with pytest.raises(HilError, match=r"no rule for \['x_new'\]"):
        _row_builder(COLUMNS + ("x_new",))
    with pytest.raises(HilError, match=r"unused rules \['late'\]"):
        _row_builder(tuple(c for c in COLUMNS if c != "late"))


def test_the_rate_watch_judges_each_window_and_lets_one_line_out_per_interval():
    """Fact: RateWatch (hil.service.timing) judges tumbling windows of cycle numbers by the periods skipped in
    them: strictly above the fraction is degraded; a warning is due at the first degraded window and then at
    most once per log_every periods, each saying how many degraded windows it covers; cycle numbers that go
    back (a restarted time master) begin a new window with no verdict and no held-back line."""
    from hil.service.timing import RateWatch

    rw = RateWatch(100, 0.05, 300)
    assert rw.close(0, 0) is False and rw.windows == 0  # the first window begins
    assert rw.close(100, 5) is False and not rw.degraded  # 5 % is not above 5 %
    assert rw.close(200, 11) is True and rw.degraded and rw.reported() == 1  # 6 %: the first line at once
    assert [rw.close(c, 11 + 10 * k) for k, c in enumerate((300, 400, 500), start=1)] == [False, False, True]
    assert rw.reported() == 3 and rw.degraded_windows == 4 and rw.worst == pytest.approx(0.10)
    assert rw.close(600, 41) is False and not rw.degraded  # on time again: the flag clears
    assert rw.close(10, 41) is False and rw.windows == 6  # went back: no verdict
    assert rw.close(110, 61) is True  # degraded, and no line held back by the old numbers
    assert "in 5 of 7 windows" in rw.summary(1e-3) and "worst window 20.0 %" in rw.summary(1e-3)
