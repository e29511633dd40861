"""The codec: typed SI payloads <-> frames of dbc/drive.dbc, with E2E checks on receive."""

from __future__ import annotations

import math
import random
from dataclasses import fields

import can
import pytest

from hil.protocol import messages as M
from hil.protocol.codec import Codec, get_codec
from hil.protocol.errors import FrameError, ProtocolError


@pytest.fixture(scope="module")
def codec() -> Codec:
    return get_codec()


def sample_values(sig, rng: random.Random) -> list:
    """Values covering a signal's full range: both ends, zero, random raws, SNA (nan)."""
    if sig.enum is not None:
        return list(sig.enum)
    raws = {sig.raw_min, sig.raw_max, min(max(0, sig.raw_min), sig.raw_max)}
    raws |= {rng.randint(sig.raw_min, sig.raw_max) for _ in range(40)}
    vals = [r * sig.scale + sig.offset for r in sorted(raws)]
    if sig.sna is not None:
        vals.append(math.nan)
    return vals


def payloads_over_range(spec, rng: random.Random):
    """Payloads in which every signal takes every sample value at least once."""
    samples = {s.name: sample_values(s, rng) for s in spec.signals}
    n = max(len(v) for v in samples.values())
    for k in range(n):
        yield spec.payload(**{name: vals[k % len(vals)] for name, vals in samples.items()})


def same(a: float, b: float, tol: float) -> bool:
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return abs(a - b) <= tol


def test_every_message_round_trips_over_its_full_range(codec):
    """Fact: for every message, every signal from raw min to raw max (and SNA) decodes to what was encoded,
    through this codec and identically through cantools' own strict decoder."""
    rng = random.Random(1)
    for spec in codec.messages.values():
        tx = codec.sender()
        rx = codec.receiver()
        n = 0
        for payload in payloads_over_range(spec, rng):
            frame = tx.encode(payload)
            assert frame.arbitration_id == spec.frame_id and frame.dlc == spec.length and not frame.is_extended_id
            back = rx.check(frame)
            assert back is not None, (spec.name, payload, rx.last_failure)
            assert type(back) is spec.payload
            ref = codec.db.decode_message(spec.frame_id, bytes(frame.data), decode_choices=False)
            for sig in spec.signals:
                sent, got = getattr(payload, sig.name), getattr(back, sig.name)
                tol = abs(sig.scale) * 1e-6
                assert same(sent, got, tol), (spec.name, sig.name, sent, got)
                if sig.enum is not None:
                    assert isinstance(got, sig.enum) and ref[sig.name] == int(sent)
                elif not math.isnan(sent):
                    assert same(float(ref[sig.name]), sent, tol), (spec.name, sig.name)
                else:
                    assert ref[sig.name] == sig.sna * sig.scale + sig.offset
            n += 1
        assert n >= 5 and rx.stats(spec.name).ok == n


def test_values_between_steps_round_to_the_nearest_step(codec):
    """Fact: physical values are quantised to the DBC resolution (round to nearest), e.g. 0.02 rad/s for w_m."""
    tx, rx = codec.sender(), codec.receiver()
    back = rx.check(tx.encode(M.MotorFb(M.DriverState.ENABLED, 100.011, -1.0004, M.MotorFault.NONE)))
    assert back.w_m == pytest.approx(100.02) and back.tau_m == pytest.approx(-1.0)


def test_payload_classes_match_the_dbc_signal_for_signal(codec):
    """Fact: each payload dataclass has exactly the DBC's non-E2E signals, in DBC order."""
    for spec in codec.messages.values():
        dbc_names = [s.name for s in spec.message.signals if s.name not in (spec.crc_signal, spec.counter_signal)]
        assert [f.name for f in fields(spec.payload)] == dbc_names


def test_decoded_values_are_typed(codec):
    """Fact: enum signals decode to their IntEnum, scaled signals to float, the cycle counter to int."""
    tx, rx = codec.sender(), codec.receiver()
    fb = rx.check(tx.encode(M.MotorFb(M.DriverState.FAULT, 1.0, 2.0, M.MotorFault.OVERSPEED)))
    assert fb.motor_state is M.DriverState.FAULT and fb.motor_fault is M.MotorFault.OVERSPEED
    assert isinstance(fb.w_m, float) and isinstance(fb.tau_m, float)
    sync = rx.check(tx.encode(M.Sync((1 << 20) - 1)))
    assert sync.cycle == (1 << 20) - 1 and type(sync.cycle) is int


@pytest.mark.parametrize(
    "payload, where, words",
    [
        (M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.CURRENT, 40.0, 0.5), "DriveCmd.tau_m_cmd", "outside"),
        (M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.CURRENT, 1.0, -0.1), "DriveCmd.i_clutch_cmd", "outside"),
        (M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.CURRENT, math.inf, 0.1), "DriveCmd.tau_m_cmd", "outside"),
        (M.DriveCmd(5, M.ClutchMode.CURRENT, 1.0, 0.1), "DriveCmd.motor_mode", "not a MotorMode"),
        (M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.CURRENT, "1.0", 0.1), "DriveCmd.tau_m_cmd", "not a number"),
        (M.Sync(1 << 20), "Sync.cycle", "outside"),
        (M.Sync(math.nan), "Sync.cycle", "no SNA"),
    ],
)
def test_encode_refuses_values_outside_the_dbc_naming_frame_and_signal(codec, payload, where, words):
    """Fact: the encoder range-checks every value; its error is one line naming frame.signal and the rule."""
    with pytest.raises(FrameError) as err:
        codec.sender().encode(payload)
    assert str(err.value).startswith(where + ":") and words in str(err.value)
    assert err.value.kind == "encode"


def test_nodes_send_and_receive_only_their_messages(codec):
    """Fact: a node's view follows the DBC's senders/receivers: the controller cannot send MotorFb, and a
    driver ignores (without counting a failure) frames addressed to other nodes."""
    ctrl, motor = codec.endpoint("Controller"), codec.endpoint("MotorDriver")
    with pytest.raises(ProtocolError, match="Controller does not send MotorFb"):
        ctrl.encode(M.MotorFb())
    enc = codec.endpoint("Encoder")
    assert motor.check(enc.encode(M.EncoderFb())) is None
    assert motor.receiver.ignored == 1 and sum(motor.receiver.totals().values()) == 0
    assert set(ctrl.rx_ids) == {0x080, 0x180, 0x190, 0x1A0, 0x200}
    assert set(motor.rx_ids) == {0x040, 0x080, 0x100, 0x700}
    assert motor.check(ctrl.encode(M.DriveCmd(M.MotorMode.TORQUE, M.ClutchMode.HOLD, 2.0, 1.0))).tau_m_cmd == 2.0


def test_counter_wraps_from_15_to_0_in_sequence(codec):
    """Fact: the alive counter runs 0..15 and wraps to 0; 40 frames in a row are all in sequence."""
    tx, rx = codec.sender("MotorDriver"), codec.receiver("Controller")
    seen = []
    for k in range(40):
        frame = tx.encode(M.MotorFb(M.DriverState.ENABLED, float(k), 0.0, M.MotorFault.NONE))
        seen.append(frame.data[1] & 0x0F)
        assert rx.check(frame) is not None
    assert seen == [k % 16 for k in range(40)]
    st = rx.stats("MotorFb")
    assert (st.ok, st.failures, st.lost) == (40, 0, 0)


def test_counter_repeat_and_jump_across_the_wrap(codec):
    """Fact: 14 -> 15 -> 0 is in sequence; a repeated 15 is counter_repeat; 15 -> 2 (step 3) is counter_jump
    and refused, and the receiver resynchronises on it (2 -> 3 is accepted again)."""
    tx, rx = codec.sender("Encoder"), codec.receiver("Controller")
    p = M.EncoderFb(M.EncoderStatus.OK, 1.0, 2.0)
    results = [rx.check(tx.encode(p, counter=c)) is not None for c in (14, 15, 15, 0, 1, 1, 15, 2, 3)]
    # 14 ok, 15 ok, 15 repeat, 0 ok (wrap), 1 ok, 1 repeat, 15 jump (step 14), 2 jump (step 3), 3 ok
    assert results == [True, True, False, True, True, False, False, False, True]
    st = rx.stats("EncoderFb")
    assert (st.counter_repeat, st.counter_jump, st.ok) == (2, 2, 5)


def test_counter_steps_up_to_max_delta_count_lost_frames(codec):
    """Fact: with max_delta_counter = 3 (AUTOSAR MaxDeltaCounter), 14 -> 1 (step 3, across the wrap) is
    accepted and counts 2 lost frames; step 4 is a counter_jump."""
    tx, rx = codec.sender("Encoder"), codec.receiver("Controller", max_delta_counter=3)
    p = M.EncoderFb()
    assert [rx.check(tx.encode(p, counter=c)) is not None for c in (14, 1, 5)] == [True, True, False]
    st = rx.stats("EncoderFb")
    assert (st.lost, st.counter_jump) == (2, 1)


def test_each_failure_kind_is_counted_separately_and_the_frame_is_dropped(codec):
    """Fact: crc, counter_repeat, counter_jump, wrong_length, unknown_id and out_of_range each have their own
    count; none of those frames yields a payload; consecutive bad frames raise the E2E fault flag."""
    tx = codec.sender("MotorDriver")
    rx = codec.receiver("Controller", fault_threshold=3)
    good = tx.encode(M.MotorFb(M.DriverState.ENABLED, 1.0, 1.0, M.MotorFault.NONE), counter=0)
    assert rx.check(good) is not None
    bad_crc = tx.encode(M.MotorFb(), counter=1)
    bad_crc.data[0] ^= 0x01
    short = can.Message(arbitration_id=0x180, is_extended_id=False, data=bytes(good.data[:6]))
    unknown = can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8))
    extended = can.Message(arbitration_id=0x180, is_extended_id=True, data=bytes(good.data))
    repeat = tx.encode(M.MotorFb(), counter=0)
    jump = tx.encode(M.MotorFb(), counter=7)
    # out of range: motor_state raw 9 is not in its VAL_ table; fix the CRC so only the range is wrong
    from hil.protocol.e2e import protect

    spec = codec.spec("MotorFb")
    raw = bytearray(tx.encode(M.MotorFb(), counter=8).data)
    raw[1] = (raw[1] & 0x0F) | (9 << 4)
    out_of_range = can.Message(arbitration_id=0x180, is_extended_id=False, data=protect(raw, 8, spec.data_ids))
    for frame in (bad_crc, short, unknown, extended, repeat, jump, out_of_range):
        assert rx.check(frame) is None
    assert rx.totals() == {"crc": 1, "counter_repeat": 1, "counter_jump": 1, "wrong_length": 1,
                           "unknown_id": 2, "out_of_range": 1}
    assert rx.last_failure.kind == "out_of_range" and rx.last_failure.signal == "motor_state"
    assert rx.e2e_faulted("MotorFb") and rx.faulted() == ("MotorFb",)
    assert rx.latest("MotorFb").w_m == 1.0  # the last good payload, untouched by the bad ones
    assert rx.check(tx.encode(M.MotorFb(), counter=9)) is not None
    assert not rx.e2e_faulted("MotorFb")


def test_sna_travels_as_nan(codec):
    """Fact: a sender reports 'not available' as nan; it travels as the DBC's SNA raw value and decodes to nan."""
    tx, rx = codec.sender("Encoder"), codec.receiver("Controller")
    frame = tx.encode(M.EncoderFb(M.EncoderStatus.FAULT, math.nan, 3.0))
    assert int.from_bytes(frame.data[2:4], "little", signed=True) == -32768
    fb = rx.check(frame)
    assert math.isnan(fb.w_f) and fb.w_o == 3.0 and fb.encoder_status is M.EncoderStatus.FAULT


def test_stateless_decode_raises_frame_error_naming_the_frame(codec):
    """Fact: Codec.decode (for tools) raises FrameError with the kind and the frame name."""
    frame = codec.encode(M.ClutchFb(M.DriverState.READY, 1.25, M.ClutchFault.NONE), counter=3)
    assert codec.decode(frame).i_clutch == pytest.approx(1.25)
    frame.data[3] ^= 0x40
    with pytest.raises(FrameError) as err:
        codec.decode(frame)
    assert err.value.kind == "crc" and err.value.frame == "ClutchFb"


def test_sync_cycle_wraps_at_2_20_and_unwraps(codec):
    """Fact: Sync.cycle is the cycle number modulo 2^20; unwrap_cycle restores the full count across the wrap."""
    tx, rx = codec.sender("TimeMaster"), codec.receiver("Controller")
    full = M.SYNC_CYCLE_MODULO - 2
    seen = full
    for k in range(5):
        sync = rx.check(tx.encode(M.Sync((full + k) % M.SYNC_CYCLE_MODULO)))
        seen = M.unwrap_cycle(seen, sync.cycle)
        assert seen == full + k
    assert sync.cycle == 2 and M.unwrap_cycle(10, 8) == 8


def test_ok_count_tells_whether_a_fresh_frame_arrived(codec):
    """Fact: ok_count(name) grows only with good frames, so a cycle can see that nothing fresh came."""
    tx, rx = codec.sender("MotorDriver"), codec.receiver("Controller")
    before = rx.ok_count("MotorFb")
    rx.check(tx.encode(M.MotorFb()))
    bad = tx.encode(M.MotorFb())
    bad.data[0] ^= 0xFF
    rx.check(bad)
    assert rx.ok_count("MotorFb") == before + 1


def test_remote_fd_and_error_frames_are_never_decoded(codec):
    """Fact: a remote frame or a CAN FD frame with a DBC id counts as wrong_length (not a classic data frame of
    the layout); an error frame is counted apart and is no frame of any message."""
    rx = codec.receiver("Controller")
    good = codec.sender("MotorDriver").encode(M.MotorFb())
    remote = can.Message(arbitration_id=0x180, is_extended_id=False, is_remote_frame=True, dlc=7)
    fd = can.Message(arbitration_id=0x180, is_extended_id=False, is_fd=True, data=bytes(good.data))
    error = can.Message(is_error_frame=True)
    assert [rx.check(m) for m in (remote, fd, error)] == [None, None, None]
    assert rx.stats("MotorFb").wrong_length == 2 and rx.error_frames == 1
    assert rx.check(good) is not None


def _at(msg: can.Message, t: float) -> can.Message:
    msg.timestamp = t
    return msg


def test_two_lost_frames_do_not_discard_the_next_good_one_with_the_config_default(codec):
    """Fact: with the `can:` defaults (MaxDeltaCounter 3), frames 1 and 2 lost, frame 3 is accepted (2 lost
    counted); a step of 4 is still a counter_jump, a repeated counter still a counter_repeat."""
    from hil.settings.can import CanConfig

    tx, rx = codec.sender("Encoder"), codec.receiver_for(CanConfig(), "Controller")
    p = M.EncoderFb()
    ok = [rx.check(_at(tx.encode(p, counter=c), 0.001 * k)) is not None for k, c in enumerate((0, 3, 7, 8, 8))]
    assert ok == [True, True, False, True, False]
    st = rx.stats("EncoderFb")
    assert (st.lost, st.counter_jump, st.counter_repeat, st.resyncs) == (2, 1, 1, 0)


def test_a_sender_silent_longer_than_resync_after_is_resynchronised_on_its_next_good_frame(codec):
    """Fact: after 0.6 s without a frame (resync_after 0.5 s), a restarted sender's counter 0 following
    counter 9 is accepted as the new reference and counted as a resync (not as lost frames, not as a
    failure); the frames after it are in sequence again. The same jump after 0.4 s is a counter_jump."""
    tx, rx = codec.sender("MotorDriver"), codec.receiver("Controller", max_delta_counter=3, resync_after=0.5)
    p = M.MotorFb(M.DriverState.READY, 1.0, 0.0, M.MotorFault.NONE)
    assert rx.check(_at(tx.encode(p, counter=9), 10.0)) is not None
    assert rx.check(_at(tx.encode(p, counter=0), 10.4)) is None  # not silent long enough: a jump
    assert rx.check(_at(tx.encode(p, counter=1), 10.401)) is not None
    assert rx.check(_at(tx.encode(p, counter=0), 11.1)) is not None  # 0.7 s of silence, then counter 0
    assert rx.check(_at(tx.encode(p, counter=1), 11.101)) is not None
    st = rx.stats("MotorFb")
    assert (st.resyncs, st.counter_jump, st.lost, st.failures, rx.resyncs) == (1, 1, 0, 1, 1)


def test_a_resync_never_passes_a_bad_crc_nor_a_frozen_counter(codec):
    """Fact: the first frame after a silence with a wrong CRC is refused as crc (no resync, the reference
    unchanged); a frozen counter sent at its period is refused as counter_repeat however long it lasts;
    after a silence a frame repeating the last counter is the new reference (a restarted sender may
    start on any value) but the next repeat is refused again."""
    tx, rx = codec.sender("MotorDriver"), codec.receiver("Controller", max_delta_counter=3, resync_after=0.5)
    p = M.MotorFb()
    assert rx.check(_at(tx.encode(p, counter=4), 1.0)) is not None
    bad = _at(tx.encode(p, counter=12), 2.0)
    bad.data[0] ^= 0x5A
    assert rx.check(bad) is None and rx.last_failure.kind == "crc"
    frozen = [rx.check(_at(tx.encode(p, counter=4), 2.0 + 0.001 * k)) for k in range(1, 200)]
    assert all(f is None for f in frozen)  # 4 after 4: the bad-CRC frame showed the sender is not silent
    st = rx.stats("MotorFb")
    assert (st.crc, st.counter_repeat, st.resyncs) == (1, 199, 0)
    assert rx.check(_at(tx.encode(p, counter=4), 3.0)) is not None  # 0.8 s silent: the new reference
    assert rx.check(_at(tx.encode(p, counter=4), 3.001)) is None
    assert rx.stats("MotorFb").resyncs == 1


def test_a_slow_message_is_never_resynchronised_by_its_own_period(codec):
    """Fact: the resync time is at least (MaxDeltaCounter + 1) cycle times of the message: StateRequest
    (100 ms) with resync_after 0.05 s and MaxDeltaCounter 3 keeps its counter check at 100 ms gaps (a
    jump is refused) and resynchronises only after more than 0.4 s."""
    tx, rx = codec.sender("Controller"), codec.receiver("MotorDriver", max_delta_counter=3, resync_after=0.05)
    req = M.StateRequest(M.DriverRequest.READY, M.DriverRequest.READY)
    assert rx.check(_at(tx.encode(req, counter=0), 0.0)) is not None
    assert rx.check(_at(tx.encode(req, counter=9), 0.1)) is None and rx.last_failure.kind == "counter_jump"
    assert rx.check(_at(tx.encode(req, counter=2), 0.55)) is not None
    assert rx.stats("StateRequest").resyncs == 1


def test_generated_word_coders_are_the_table_functions_bit_for_bit(codec):
    """Fact: each message's generated encoder and decoder (hil.protocol.spec.word_encoder / word_decoder, the
    sender's and receiver's per-frame path) give exactly what to_word and from_word give, value for value and
    bit for bit, over every signal's range and at every raw just outside it, with the same errors."""
    from hil.protocol.spec import (RawOutOfRange, bit_fields, decode_table, encode_table, from_word, slot_fields,
                                   to_word, word_decoder, word_encoder)

    rng = random.Random(7)
    for spec in codec.messages.values():
        flds = bit_fields(spec) or slot_fields(spec)
        names = tuple(s.name for s in spec.signals)
        etab, dtab = encode_table(spec, flds), decode_table(spec, flds)
        enc, dec = word_encoder(names, etab), word_decoder(spec.payload, dtab)
        for payload in payloads_over_range(spec, rng):
            word = to_word(etab, [getattr(payload, n) for n in names])
            assert enc(payload) == word, (spec.name, payload)
            ref, got = from_word(dtab, word), dec(word)
            for n, a in zip(names, ref):
                b = getattr(got, n)
                assert type(a) is type(b) and (a == b or (a != a and b != b)), (spec.name, n, a, b)
                if isinstance(a, float):
                    assert math.copysign(1.0, a) == math.copysign(1.0, b)
        for k, s in enumerate(spec.signals):  # a value beyond the range: the same refusal
            if s.enum is None:
                bad = spec.payload(**{n: (s.raw_max + 1) * s.scale + s.offset if n == s.name else
                                      getattr(spec.payload(), n) for n in names})
                with pytest.raises(ValueError):
                    to_word(etab, [getattr(bad, n) for n in names])
                with pytest.raises(ValueError):
                    enc(bad)
        for word in (rng.getrandbits(8 * spec.length) for _ in range(200)):  # raws outside the ranges too
            try:
                ref = from_word(dtab, word)
            except RawOutOfRange as exc:
                with pytest.raises(RawOutOfRange) as got:
                    dec(word)
                assert (got.value.signal, got.value.detail) == (exc.signal, exc.detail)
                continue
            assert list(ref) == [getattr(dec(word), n) for n in names] or any(v != v for v in ref)
