"""End-to-end protection: AUTOSAR E2E profile 2 (CRC8-H2F + 4-bit alive counter), as in cantools.

Layout of every protected frame (checked against the DBC when the codec loads):

    byte 0          CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xor-out 0xFF) over bytes 1..n-1, then the data id
    byte 1 bits 0-3 alive counter 0..15, +1 per frame sent, wraps 15 -> 0

The data id depends on the counter (profile 2's DataIDList): ``data_id_list(base)[k] = base + k``,
with ``base = E2EDataID`` of the message (a multiple of 16, so the lists of two messages never share
a value: a frame of one message that reaches a receiver under another's id fails its CRC).

The arithmetic is ``cantools.autosar.end_to_end.compute_profile2_crc`` (which calls crccheck's
``Crc8Autosar``); this module only precomputes crccheck's polynomial as a 256-entry table, because
crccheck's bitwise loop costs about 4.8 us per frame and a control cycle checks four to six frames.
``tests/test_protocol_e2e.py`` checks the table against cantools on random payloads and all data ids.

Receiver side (``counter_delta``): profile 2's counter check with ``MaxDeltaCounter``.
"""

from __future__ import annotations

from crccheck.crc import Crc8Autosar

# The failure kinds a receiver counts, each separately (see codec.Receiver).
FAILURE_KINDS = ("crc", "counter_repeat", "counter_jump", "wrong_length", "unknown_id", "out_of_range")

COUNTER_MODULO = 16  # profile 2: 4-bit counter, every value used
DATA_ID_LIST_LENGTH = 16


def _table(poly: int) -> bytes:
    out = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out[byte] = crc
    return bytes(out)


# crccheck's own parameters of CRC-8/AUTOSAR (H2F), not retyped here
_POLY = Crc8Autosar._poly
_INIT = Crc8Autosar._initvalue
_XOROUT = Crc8Autosar._xor_output
_TABLE = _table(_POLY)


def profile2_crc(payload: bytes | bytearray, data_id: int) -> int:
    """Profile 2 CRC of a frame: bytes 1..n-1 then the data id; equals cantools' compute_profile2_crc."""
    table = _TABLE
    crc = _INIT
    for byte in payload[1:]:  # a slice's iterator: about 0.1 us less than indexing by range
        crc = table[crc ^ byte]
    return table[crc ^ data_id] ^ _XOROUT


def data_id_list(base: int) -> tuple[int, ...]:
    """Profile 2 DataIDList of a message: the data id used with counter k is ``base + k``."""
    if not 0 <= base <= 256 - DATA_ID_LIST_LENGTH:
        raise ValueError(f"E2E data id base {base} must be in 0..{256 - DATA_ID_LIST_LENGTH}")
    return tuple(base + k for k in range(DATA_ID_LIST_LENGTH))


def protect(payload: bytearray, counter: int, data_ids: tuple[int, ...]) -> bytearray:
    """Write the counter into byte 1 bits 0-3 and the CRC into byte 0 (in place; returns payload)."""
    counter &= 0x0F
    payload[1] = (payload[1] & 0xF0) | counter
    payload[0] = profile2_crc(payload, data_ids[counter])
    return payload


def counter_delta(previous: int, counter: int) -> int:
    """Steps from ``previous`` to ``counter`` modulo 16: 0 repeat, 1 in sequence, >1 frames lost."""
    return (counter - previous) % COUNTER_MODULO
