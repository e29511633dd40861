"""E2E profile 2: the codec's CRC is cantools' AUTOSAR profile 2 CRC, bit for bit."""

from __future__ import annotations

import numpy as np
from cantools.autosar.end_to_end import check_profile2_crc, compute_profile2_crc

from hil.protocol import e2e
from hil.protocol.codec import get_codec
from hil.protocol.messages import MotorFb


def crc8_h2f(data: bytes) -> int:
    """CRC-8/AUTOSAR of data by the codec's own precomputed table, init and xor-out (hil.protocol.e2e)."""
    crc = e2e._INIT
    for byte in data:
        crc = e2e._TABLE[crc ^ byte]
    return crc ^ e2e._XOROUT


def test_crc8_h2f_check_value():
    """Fact: CRC-8/AUTOSAR (H2F, poly 0x2F) of b'123456789' is 0xDF (the standard check value)."""
    assert crc8_h2f(b"123456789") == 0xDF


def test_profile2_crc_equals_cantools_for_random_payloads_and_every_data_id():
    """Fact: for 2..8-byte payloads and all 256 data ids, profile2_crc == cantools' compute_profile2_crc."""
    rng = np.random.default_rng(2)
    for n in range(2, 9):
        payloads = rng.integers(0, 256, size=(64, n), dtype=np.uint8)
        for k, row in enumerate(payloads):
            data = bytes(row)
            for data_id in range(k % 4, 256, 4):
                assert e2e.profile2_crc(data, data_id) == compute_profile2_crc(data, data_id)


def test_encoded_frames_pass_cantools_profile2_check():
    """Fact: every frame the codec sends passes cantools' check_profile2_crc with the message's data id for
    its counter (data id = E2EDataID + counter)."""
    codec = get_codec()
    tx = codec.sender("MotorDriver")
    spec = codec.spec("MotorFb")
    for k in range(32):
        frame = tx.encode(MotorFb(w_m=float(k)))
        counter = frame.data[1] & 0x0F
        assert counter == k % 16
        assert check_profile2_crc(bytes(frame.data), spec.data_ids[counter])
        assert spec.data_ids[counter] == 0x40 + counter


def test_data_id_lists_of_messages_are_disjoint():
    """Fact: no two messages share a data id, so a frame under a wrong id fails its CRC."""
    codec = get_codec()
    ids = [d for s in codec.messages.values() for d in s.data_ids]
    assert len(ids) == len(set(ids)) == 16 * len(codec.messages)


def test_a_frame_replayed_under_another_message_id_fails_crc():
    """Fact: masquerade: MotorFb bytes sent with EncoderFb's id (same length cut) are refused as crc."""
    codec = get_codec()
    rx = codec.receiver("Controller")
    frame = codec.sender("MotorDriver").encode(MotorFb(w_m=5.0))
    frame.arbitration_id = codec.spec("EncoderFb").frame_id
    frame.data = frame.data[:6]
    frame.dlc = 6
    assert rx.check(frame) is None and rx.totals()["crc"] == 1
