"""The direct in-process path (hil.protocol.direct): the frames' values without the frames."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from rigs import config, scenario

from hil.bench.can_backend import needs_frames, run_can
from hil.protocol import messages as M
from hil.protocol.codec import get_codec
from hil.protocol.direct import direct_pair
from hil.protocol.errors import FrameError, ProtocolError
from hil.protocol.spec import quantiser

TIMING = ("late", "t_read", "t_update", "t_write", "solve_time")  # wall-clock measurements, not the run's physics


def values(sig, rng: random.Random) -> list:
    """Every raw of the range's ends and 60 random ones, between steps too, plus SNA and enum members."""
    if sig.enum is not None:
        return list(sig.enum)
    raws = [sig.raw_min, sig.raw_max] + [rng.randint(sig.raw_min, sig.raw_max) for _ in range(60)]
    vals = [(r + rng.uniform(-0.49, 0.49)) * sig.scale + sig.offset for r in raws]
    vals = [min(max(v, min(sig.minimum, sig.maximum)), max(sig.minimum, sig.maximum)) for v in vals]
    return vals + ([math.nan] if sig.sna is not None else [])


def same(a, b) -> bool:
    return (a != a and b != b) or (a == b and type(a) is type(b))


def test_the_quantiser_of_every_message_gives_what_encode_and_check_give():
    """Fact: for every message of the DBC, each value through the quantiser is bit for bit (and type for
    type: enum member, float, int) what a frame carries after Sender.encode and Receiver.check."""
    codec, rng = get_codec(), random.Random(7)
    for spec in codec.messages.values():
        q, tx, rx = quantiser(spec), codec.sender(), codec.receiver()
        samples = {s.name: values(s, rng) for s in spec.signals}
        for k in range(max(len(v) for v in samples.values())):
            p = spec.payload(**{n: v[k % len(v)] for n, v in samples.items()})
            framed, direct = rx.check(tx.encode(p)), q(p)
            assert framed is not None, (spec.name, p, rx.last_failure)
            for s in spec.signals:
                assert same(getattr(framed, s.name), getattr(direct, s.name)), (spec.name, s.name, p)


@pytest.mark.parametrize("payload", [
    M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.CURRENT, 40.0, 0.5),
    M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.CURRENT, math.inf, 0.1),
    M.DriveCmd(5, M.ClutchMode.CURRENT, 1.0, 0.1),
    M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.CURRENT, "1.0", 0.1),
])
def test_a_value_no_frame_can_carry_is_the_senders_error(payload):
    """Fact: a port refuses what the sender refuses, with the sender's one-line FrameError (frame.signal)."""
    ctrl, drives = direct_pair()
    with pytest.raises(FrameError) as framed:
        get_codec().sender("Controller").encode(payload)
    with pytest.raises(FrameError) as direct:
        ctrl.send(payload)
    assert str(direct.value) == str(framed.value)
    assert drives.poll() is None


def test_each_end_sends_only_its_nodes_messages_in_order():
    """Fact: the Controller's end sends DriveCmd (not MotorFb), the drives' end MotorFb and Sync; each end
    polls what the other sent, first in first out, then None."""
    ctrl, drives = direct_pair()
    with pytest.raises(ProtocolError):
        ctrl.send(M.MotorFb())
    drives.send(M.MotorFb(M.DriverState.READY, 1.234, 0.5, M.MotorFault.NONE))
    drives.send(M.Sync(7))
    assert ctrl.poll() == M.MotorFb(M.DriverState.READY, 1.24, 0.5, M.MotorFault.NONE)
    assert ctrl.poll() == M.Sync(7) and ctrl.poll() is None and drives.poll() is None


def test_a_bound_sender_and_drain_hand_over_what_send_and_poll_do():
    """Fact: ``sender(cls)`` refuses a message the end does not send, hands a payload over as ``send`` does
    (the frame's quantised values, the sender's FrameError for a value no frame carries), and ``drain``
    returns every waiting payload in order, then nothing."""
    ctrl, drives = direct_pair()
    with pytest.raises(ProtocolError):
        drives.sender(M.DriveCmd)
    send_fb, send_sync = drives.sender(M.MotorFb), drives.sender(M.Sync)
    handed = send_fb(M.MotorFb(M.DriverState.READY, 1.234, 0.5, M.MotorFault.NONE))
    assert handed == M.MotorFb(M.DriverState.READY, 1.24, 0.5, M.MotorFault.NONE)
    send_sync(M.Sync(7))
    drives.send(M.Sync(8))
    with pytest.raises(FrameError) as bound:
        send_fb(M.MotorFb(M.DriverState.READY, math.inf, 0.5, M.MotorFault.NONE))
    with pytest.raises(FrameError) as plain:
        drives.send(M.MotorFb(M.DriverState.READY, math.inf, 0.5, M.MotorFault.NONE))
    assert str(bound.value) == str(plain.value)
    assert ctrl.drain() == [handed, M.Sync(7), M.Sync(8)]
    assert drives.sent == 3 and ctrl.drain() == () and ctrl.poll() is None


def test_a_run_needs_frames_for_a_can_log_and_message_faults_only():
    """Fact: the bench's lockstep backend needs frames for a CAN log or a fault on a message (it acts on
    frames), not for faults on nodes, encoders or the coil."""
    assert not needs_frames(scenario("fw-stuck-encoder"))
    assert needs_frames(scenario("fw-bad-crc")) and needs_frames(scenario("step"), can_log="x.blf")


@pytest.mark.parametrize("strategy, scn", [
    ("predictive", {"duration": 0.4, "reference": {"steps": [[0.0, 20.0], [0.2, 25.0]]}, "load": 0.3}),
    ("baseline", {"duration": 0.6, "reference": 15.0, "load": 0.2,
                  "faults": [{"kind": "silence", "node": "ClutchDriver", "start": 0.2, "end": 0.25}]}),
])
def test_a_lockstep_run_is_the_same_through_the_direct_path_as_through_frames(strategy, scn):
    """Fact: service + virtual hardware in lockstep give the same telemetry, row by row and bit for bit,
    whether the payloads travel as frames on a virtual bus (codec, E2E) or directly (timing columns aside:
    they are wall-clock measurements); also through a driver's silence and the stale-feedback fault."""
    cfg, s = config(), scenario(scn)
    framed, fi = run_can(cfg, s, strategy, frames=True)
    direct, di = run_can(cfg, s, strategy)
    assert (fi["transport"], di["transport"]) == ("frames", "direct")
    assert fi["frames_sent_hw"] == di["frames_sent_hw"] and fi["commands"] == di["commands"] > 0
    assert (fi["state"], fi["fault"]) == (di["state"], di["fault"])
    for name in framed:
        if name not in TIMING:
            assert np.array_equal(framed[name], direct[name], equal_nan=True), name
