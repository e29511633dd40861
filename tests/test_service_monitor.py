"""The service's picture of the drive (hil.service.monitor.FeedbackMonitor) on its own: freshness limits per
message, the E2E window, the Willis residual and the driver checks, the frames handed in as the link
does, a fake receiver for the E2E counts, no bus (the monitor does no I/O)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from rigs import config

from hil.errors import ConfigError
from hil.model import Params
from hil.protocol import messages as M
from hil.protocol.codec import get_codec
from hil.service.monitor import NEVER, FeedbackMonitor

DT = 1e-3


class FakeReceiver:
    """The messages with too many bad frames in a row, as hil.protocol.receiver.Receiver reports them."""

    fault_threshold = 10

    def __init__(self):
        self.bad: list[str] = []

    def faulted(self) -> list[str]:
        return self.bad


FRAMES = {"MotorFb": M.MotorFb(M.DriverState.READY, 0.0, 0.0), "EncoderFb": M.EncoderFb(M.EncoderStatus.OK, 0.0, 0.0),
          "ClutchFb": M.ClutchFb(M.DriverState.READY, 0.0)}


def monitor(**watchdog):
    cfg = config({f"watchdog.{k}": v for k, v in watchdog.items()})
    rx = FakeReceiver()
    mon = FeedbackMonitor(cfg, Params.from_config(cfg), cfg.service.watchdog, get_codec(None), rx, DT)
    return cfg, rx, mon


def heard(rx, mon, cycle, names=("MotorFb", "EncoderFb", "ClutchFb")):
    """A good frame of each of ``names`` came (as the link hands them in), then the cycle's refresh."""
    for n in names:
        mon.take(FRAMES[n])
    mon.refresh(cycle)


def test_control_cycle_message_goes_stale_after_stale_timeout_and_clutch_after_its_own_period():
    """Fact: MotorFb and EncoderFb (sent every control cycle) are stale after watchdog.stale_timeout seconds
    (whole cycles) without a good frame; ClutchFb (10 ms in drive.dbc) only after the longer of that and
    can.timeout_cycles of its own period (here 3 x 10 ms > 5 ms)."""
    cfg, rx, mon = monitor(stale_timeout=0.005)
    assert "never received" in mon.stale(0) and mon.age("MotorFb", 0) == NEVER
    heard(rx, mon, 0)
    assert mon.stale(4) == ""
    assert mon.stale(5) == ("MotorFb missing for 5 ms (5 cycles; limit 5 ms); EncoderFb missing for 5 ms "
                            "(5 cycles; limit 5 ms)")
    limit = mon.watch["ClutchFb"].limit
    assert limit > 5 and limit == round(cfg.can.timeout(get_codec(None).spec("ClutchFb"), DT) / DT)
    assert "ClutchFb" not in mon.stale(limit - 1)
    assert "ClutchFb missing for 30 ms (30 cycles; limit 30 ms)" in mon.stale(limit)


def test_a_deprecated_stale_cycles_is_read_as_seconds_with_one_warning(caplog):
    """Fact: the deprecated watchdog.stale_cycles (control cycles) still works: it is read as stale_timeout =
    stale_cycles / rate_hz, with one warning line naming both keys; both keys at once is a problem."""
    with caplog.at_level("WARNING", logger="hil.config"):
        cfg, rx, mon = monitor(stale_cycles=7)
    warned = [r.getMessage() for r in caplog.records if "deprecated" in r.getMessage()]
    assert len(warned) == 1 and "stale_cycles" in warned[0] and "stale_timeout = 0.007 s" in warned[0]
    assert cfg.service.watchdog.stale_timeout == 0.007 and mon.watch["MotorFb"].limit == 7
    with pytest.raises(ConfigError, match="stale_cycles = 7: is deprecated and service.watchdog.stale_timeout"):
        monitor(stale_cycles=7, stale_timeout=0.01)


def test_e2e_window_counts_only_e2e_kinds_and_forgets_old_failures():
    """Fact: e2e_errors E2E failures within e2e_window_s (whole cycles) are a cause; an unknown id is not an
    E2E failure; failures older than the window are forgotten."""
    _, rx, mon = monitor(e2e_errors=3, e2e_window_s=0.01)
    crc = SimpleNamespace(kind="crc", frame="MotorFb", detail="bad CRC")
    mon.bad_frame(SimpleNamespace(kind="unknown_id", frame="0x7ff", detail=""), 0)
    assert mon.e2e_failures == 0
    for c in (1, 2):
        mon.bad_frame(crc, c)
    assert mon.e2e_cause(2) == ""
    mon.bad_frame(crc, 5)
    assert mon.e2e_cause(5) == "3 bad frames within 10 cycles (0.01 s, limit 3)"
    assert mon.e2e_cause(11) == ""  # cycle 1 left the window: two remain
    assert mon.e2e_failures == 3
    rx.bad = ["DriveCmd"]
    assert "DriveCmd: 10 bad frames in a row" in mon.e2e_cause(11)


def test_willis_residual_needs_a_mismatch_beyond_tolerance_for_willis_cycles():
    """Fact: w_o = a w_m + b w_f within willis_tolerance + 2 % |w_o| is plausible; a mismatch beyond it
    (a slipping gear or a broken encoder) becomes a cause after willis_cycles consecutive cycles."""
    cfg, rx, mon = monitor(willis_tolerance=1.0, willis_cycles=3)
    p = Params.from_config(cfg)
    w_m, w_f = 100.0, 40.0
    w_o = p.a * w_m + p.b * w_f
    mon.take(M.MotorFb(M.DriverState.ENABLED, w_m, 0.0))
    mon.take(M.EncoderFb(M.EncoderStatus.OK, w_f, w_o + 0.9 + 0.02 * abs(w_o)))
    for _ in range(5):
        mon.count_willis()
    assert mon.willis_residual() == 0.0 and mon.willis_cause() == ""
    mon.take(M.EncoderFb(M.EncoderStatus.OK, w_f, w_o + 1.1 + 0.02 * abs(w_o)))
    mon.count_willis()
    mon.count_willis()
    assert mon.willis_residual() > 1.0 and mon.willis_cause() == ""
    mon.count_willis()
    assert "for 3 cycles (tolerance 1 rad/s + 2 %)" in mon.willis_cause()
    mon.clear_after_reset()
    assert mon.willis_cause() == ""


def test_driver_checks_name_the_driver_and_the_missing_measurement():
    """Fact: a driver in FAULT is named with its fault code, a not-available (SNA, NaN) speed is a cause,
    and INIT waits for both drivers to report READY."""
    _, rx, mon = monitor()
    heard(rx, mon, 0)
    mon.take(M.MotorFb(M.DriverState.FAULT, 0.0, 0.0, M.MotorFault.OVERSPEED))
    mon.take(M.ClutchFb(M.DriverState.READY, 0.0))
    mon.take(M.EncoderFb(M.EncoderStatus.OK, float("nan"), 0.0))
    cause = mon.driver_cause()
    assert "MotorDriver FAULT (OVERSPEED)" in cause and "EncoderFb speed not available" in cause
    assert mon.drivers_in_fault() == ["MotorDriver"]
    mon.take(M.MotorFb(M.DriverState.DISABLED, 0.0, 0.0))
    mon.take(M.EncoderFb(M.EncoderStatus.OK, 0.0, 0.0))
    assert mon.driver_cause() == "" and mon.not_ready(1) == "MotorDriver DISABLED"
    mon.take(M.MotorFb(M.DriverState.READY, 0.0, 0.0))
    assert mon.not_ready(1) == ""


def test_observe_returns_the_cycles_health_and_the_feedback_with_ages():
    """Fact: once per cycle the monitor returns one immutable Health snapshot (checks, reported states,
    ages in cycles) and the strategies' Feedback: the latest good values, each with the age of its frame
    in seconds (EncoderFb's for both encoder speeds); before any frame the values are nan and the ages
    NEVER; a frame that comes later changes the next snapshot, not this one."""
    _, rx, mon = monitor(stale_timeout=0.003)
    h, fb = mon.observe(0)
    assert h.stale and h.not_ready.startswith("not heard from") and h.age_motor == NEVER
    assert h.motor_state is None and fb.w_m != fb.w_m and fb.tau_m != fb.tau_m
    mon.take(M.MotorFb(M.DriverState.READY, 10.0, 1.5))
    mon.take(M.EncoderFb(M.EncoderStatus.OK, 12.0, 11.0))
    mon.take(M.ClutchFb(M.DriverState.READY, 0.25))
    h1, fb1 = mon.observe(1)
    assert h.motor_state is None  # the earlier snapshot is as it was
    assert (h1.stale, h1.driver, h1.not_ready, h1.e2e, h1.willis) == ("", "", "", "", "")
    assert (fb1.w_m, fb1.w_f, fb1.w_o, fb1.i_clutch, fb1.tau_m) == (10.0, 12.0, 11.0, 0.25, 1.5)
    mon.take(M.MotorFb(M.DriverState.READY, 10.0, 1.5))
    h3, fb3 = mon.observe(3)
    assert (h3.age_motor, h3.age_encoder, h3.age_clutch) == (0, 2, 2)
    assert (fb3.age_m, fb3.age_f, fb3.age_o, fb3.age_i) == (0.0, 2 * DT, 2 * DT, 2 * DT)
    assert h3.motor_state == M.DriverState.READY and h3.fresh_since(2) is False and h3.fresh_since(0)
