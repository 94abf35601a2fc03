"""CAN checksums: the CRC catalogue and a bitwise CRC written here, the AUTOSAR E2E CRC over
data ID and payload, and opendbc's Toyota checksum rule on the real RAV4 log.

Every expected value comes from an independent reference."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from real_rav4 import need_rav4, toyota_frames
from reference_crc import ref_crc8

from conftest import FAST
from service.can.checksums import CHECKSUMS, crc8_j1850, e2e_crc8, toyota_checksum

# -- 1. checksums ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("poly", "init", "xorout", "check"),
    [
        (0x1D, 0xFF, 0xFF, 0x4B),  # CRC-8/SAE-J1850
        (0x07, 0x00, 0x00, 0xF4),  # CRC-8/SMBUS
        (0x2F, 0xFF, 0xFF, 0xDF),  # CRC-8/AUTOSAR
        (0x1D, 0xFD, 0x00, 0x7E),  # CRC-8/I-CODE
    ],
)
def test_reference_crc_matches_the_catalogue(poly: int, init: int, xorout: int, check: int) -> None:
    # The reference itself is checked against several catalogue entries before it judges anything.
    assert ref_crc8(b"123456789", poly, init, xorout) == check


def test_crc8_j1850_catalogue_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    assert crc8_j1850(b"") == 0x00  # init 0xFF xor-out 0xFF over nothing
    # a different start value, final XOR 0xFF still applied: CRC-8/I-CODE check value ^ 0xFF
    assert crc8_j1850(b"123456789", init=0xFD) == 0x7E ^ 0xFF


@FAST
@given(st.binary(min_size=0, max_size=64))
def test_crc8_j1850_equals_bitwise_reference(data: bytes) -> None:
    assert crc8_j1850(data) == ref_crc8(data, 0x1D, 0xFF, 0xFF)


@FAST
@given(
    payload=st.binary(min_size=1, max_size=8),
    crc_index=st.integers(0, 7),
    data_id=st.integers(0, 0xFFFF),
    frame_id=st.integers(0, 0x7FF),
)
def test_e2e_crc8_is_j1850_over_data_id_and_payload_without_crc(
    payload: bytes, crc_index: int, data_id: int, frame_id: int
) -> None:
    crc_index %= len(payload)
    body = bytes([data_id & 0xFF, data_id >> 8]) + payload[:crc_index] + payload[crc_index + 1:]
    expected = ref_crc8(body, 0x1D, 0xFF, 0xFF)
    assert e2e_crc8(frame_id, payload, crc_index, data_id) == expected
    # the CRC byte's own content and the CAN ID do not enter the CRC
    other = bytearray(payload)
    other[crc_index] ^= 0xA5
    assert e2e_crc8(frame_id ^ 0x155, bytes(other), crc_index, data_id) == expected
    assert CHECKSUMS["e2e_crc8_j1850"] is e2e_crc8


def test_e2e_crc8_every_single_bit_flip_is_detected() -> None:
    data = bytes([0, 0x31, 0x42, 0x53, 0x64, 0x75, 0x86, 0x97])
    good = e2e_crc8(0xC0, data, 0, 0xC0)
    for byte in range(1, 8):
        for bit in range(8):
            flipped = bytearray(data)
            flipped[byte] ^= 1 << bit
            assert e2e_crc8(0xC0, bytes(flipped), 0, 0xC0) != good
    # a different data ID (masquerade) changes the CRC too
    assert e2e_crc8(0xC0, data, 0, 0xC1) != good


def ref_toyota(frame_id: int, data: bytes) -> int:
    """opendbc's toyota_checksum: length + bytes of the address + data[:-1], modulo 256."""
    return (len(data) + (frame_id & 0xFF) + (frame_id >> 8) + sum(data[:-1])) & 0xFF


def test_toyota_checksum_validates_every_speed_frame_of_the_real_log() -> None:
    need_rav4()
    speed = [d for _, fid, d in toyota_frames() if fid == 0xB4]
    assert len(speed) == 2487
    for data in speed:
        assert ref_toyota(0xB4, data) == data[7]  # the reference agrees with the car
        assert toyota_checksum(0xB4, data, 7, 0) == data[7]
    assert CHECKSUMS["toyota"] is toyota_checksum


def test_toyota_checksum_one_bit_flip_fails() -> None:
    need_rav4()
    data = next(d for _, fid, d in toyota_frames() if fid == 0xB4 and any(d[:7]))
    for byte in range(8):
        for bit in range(8):
            flipped = bytearray(data)
            flipped[byte] ^= 1 << bit
            assert toyota_checksum(0xB4, bytes(flipped), 7, 0) != flipped[7], (byte, bit)


def test_toyota_checksum_hand_computed() -> None:
    # 0x2E4 (two address bytes), 8 bytes: 8 + 0xE4 + 0x02 + (1+2+...+7) = 8 + 228 + 2 + 28 = 266
    data = bytes([1, 2, 3, 4, 5, 6, 7, 0])
    assert toyota_checksum(0x2E4, data, 7, 0) == 266 & 0xFF


