"""100 000 random frames: the receiver never crashes, never passes a bad frame, counts each under its kind.

The expected kind of every frame comes from an independent oracle built on cantools alone
(``check_profile2_crc``, ``Message.decode`` with choices and scaling, the DBC's min/max), not on the
codec's compiled tables. A second receiver on the cantools fallback path (the specs without their
compiled layouts) sees the same frames and must agree with the fast one frame for frame.
"""

from __future__ import annotations

from dataclasses import replace

import can
import numpy as np
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc

from hil.protocol.codec import Receiver, get_codec

N = 100_000


def oracle_range_ok(message, data: bytes) -> bool:
    """cantools' view: named raw values (enum members, SNA) are fine; other values within [min, max];
    a raw value with no name on an enum signal is out of range."""
    values = message.decode(data, decode_choices=True, scaling=True)
    for sig in message.signals:
        v = values[sig.name]
        if not isinstance(v, (int, float)):  # a NamedSignalValue
            continue
        is_enum = any(str(label) != "SNA" for label in (sig.choices or {}).values())
        if is_enum or not sig.minimum - 1e-9 <= v <= sig.maximum + 1e-9:
            return False
    return True


def test_random_frames_are_counted_under_their_kind():
    """Fact: none of 100 000 random frames (random ids incl. extended, lengths 0..8, payloads; a share
    with valid CRCs and random or sequential counters) crashes the receiver; every frame the oracle
    calls bad returns None and is counted under the oracle's kind; every good one is passed on; the
    receiver on the cantools path returns the same payload (repr) or the same Failure for every frame."""
    codec = get_codec()
    db = codec.db
    rx = codec.receiver()  # a monitor: every message of the DBC
    specs = list(codec.messages.values())
    assert all(s.layout is not None for s in specs)  # rx runs the compiled shift-and-mask path
    ref = Receiver([replace(s, layout=None) for s in specs], set(codec.by_id))  # cantools unpacks
    rng = np.random.default_rng(5)

    kind_of = rng.random(N)
    ids = rng.integers(0, 0x800, N)
    ext_ids = rng.integers(0, 1 << 29, N)
    pick = rng.integers(0, len(specs), N)
    lengths = rng.integers(0, 9, N)
    payload = rng.integers(0, 256, size=(N, 8), dtype=np.uint8)
    counters = rng.integers(0, 16, N)
    coin = rng.random(N)

    expected = {"ok": 0, "crc": 0, "counter_repeat": 0, "counter_jump": 0, "wrong_length": 0,
                "unknown_id": 0, "out_of_range": 0}
    last: dict[int, int] = {}
    next_counter: dict[int, int] = {}
    passed = 0
    for k in range(N):
        extended = False
        if kind_of[k] < 0.15:  # anything at all
            frame_id, length = int(ids[k]), int(lengths[k])
            data = bytes(payload[k, :length])
        elif kind_of[k] < 0.20:  # extended-format ids
            extended, frame_id, length = True, int(ext_ids[k]), int(lengths[k])
            data = bytes(payload[k, :length])
        else:  # a DBC id, mostly the right length, many with a valid CRC
            spec = specs[pick[k]]
            frame_id = spec.frame_id
            length = spec.length if coin[k] < 0.9 else int(lengths[k])
            data = bytearray(payload[k, :length])
            if length == spec.length and kind_of[k] < 0.8:
                c = int(counters[k]) if coin[k] < 0.3 else next_counter.get(frame_id, 0)
                next_counter[frame_id] = (c + 1) % 16
                data[1] = (data[1] & 0xF0) | c
                data = apply_profile2_crc(bytes(data), spec.data_ids[c])
            data = bytes(data)
        msg = can.Message(arbitration_id=frame_id, is_extended_id=extended, data=data, dlc=length, check=False)

        # --- the oracle ------------------------------------------------------------------------------
        message = None if extended else next((m for m in db.messages if m.frame_id == frame_id), None)
        if message is None:
            kind = "unknown_id"
        elif length != message.length:
            kind = "wrong_length"
        else:
            spec = codec.spec(message.name)
            c = data[1] & 0x0F
            if not check_profile2_crc(data, spec.data_ids[c]):
                kind = "crc"
            else:
                prev = last.get(frame_id)
                step = None if prev is None else (c - prev) % 16
                if step == 0:
                    kind = "counter_repeat"
                else:
                    last[frame_id] = c
                    if step is not None and step > 1:
                        kind = "counter_jump"
                    else:
                        kind = "ok" if oracle_range_ok(message, data) else "out_of_range"
        expected[kind] += 1

        got = rx.check(msg)  # must not raise
        same = ref.check(msg)
        assert repr(got) == repr(same), (k, msg, got, same)
        assert got is not None or rx.last_failure == ref.last_failure, (k, rx.last_failure, ref.last_failure)
        if kind == "ok":
            assert got is not None, (k, msg, rx.last_failure)
            passed += 1
        else:
            assert got is None, (k, kind, msg, got)
            assert rx.last_failure.kind == kind, (k, kind, rx.last_failure)

    totals = rx.totals()
    assert totals == {k: v for k, v in expected.items() if k != "ok"} == ref.totals()
    assert passed == expected["ok"] == sum(rx.stats(s.name).ok for s in specs)
    assert all(v > 100 for v in expected.values()), expected  # every kind was exercised
