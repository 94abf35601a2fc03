"""A CRC-8 straight from its definition, the reference the codec's CRCs are judged by."""

from __future__ import annotations


def ref_crc8(data: bytes, poly: int, init: int, xorout: int) -> int:
    """Bitwise, non-reflected CRC-8 straight from the definition (no table)."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xorout
