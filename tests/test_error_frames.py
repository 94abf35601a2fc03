"""Error frames (``service.can.error_frames``) as linux/can/error.h defines them.

Every expected value comes from an independent reference."""

from __future__ import annotations

import pytest

from service.can.error_frames import decode_error_frame

# -- 9. error frames ------------------------------------------------------------------------------

# linux/include/uapi/linux/can/error.h
ERR_FLAG = 0x20000000
ERR_CRTL = 0x00000004
ERR_BUSOFF = 0x00000040
ERR_RESTARTED = 0x00000100
CRTL_RX_OVERFLOW, CRTL_RX_WARNING, CRTL_TX_WARNING = 0x01, 0x04, 0x08
CRTL_RX_PASSIVE, CRTL_TX_PASSIVE, CRTL_ACTIVE = 0x10, 0x20, 0x40


def ctrl_data(status: int) -> bytes:
    return bytes([0, status, 0, 0, 0, 0, 0, 0])


def test_error_frame_bus_off() -> None:
    for can_id in (ERR_BUSOFF, ERR_BUSOFF | ERR_FLAG):
        state = decode_error_frame(can_id, bytes(8))
        assert state.bus_off and state.faulty and not state.recovered


@pytest.mark.parametrize("status", [CRTL_RX_PASSIVE, CRTL_TX_PASSIVE,
                                    CRTL_RX_PASSIVE | CRTL_TX_WARNING])
def test_error_frame_error_passive(status: int) -> None:
    state = decode_error_frame(ERR_CRTL, ctrl_data(status))
    assert state.error_passive and state.faulty and not state.bus_off


@pytest.mark.parametrize("status", [CRTL_RX_WARNING, CRTL_TX_WARNING, CRTL_RX_OVERFLOW])
def test_error_frame_warning_is_not_faulty(status: int) -> None:
    state = decode_error_frame(ERR_CRTL, ctrl_data(status))
    assert not state.faulty
    assert state.warning is bool(status & (CRTL_RX_WARNING | CRTL_TX_WARNING))


def test_error_frame_passive_bits_need_the_controller_class() -> None:
    # data[1] is the controller status only when CAN_ERR_CRTL is set (else e.g. a protocol
    # error's details): 0x10 there must not read as error-passive
    state = decode_error_frame(0x00000008, ctrl_data(CRTL_RX_PASSIVE))  # CAN_ERR_PROT
    assert not state.error_passive and not state.faulty


def test_error_frame_restarted_and_back_to_active() -> None:
    restarted = decode_error_frame(ERR_RESTARTED, bytes(8))
    assert restarted.recovered and not restarted.faulty
    active = decode_error_frame(ERR_CRTL, ctrl_data(CRTL_ACTIVE))
    assert active.recovered and not active.faulty


@pytest.mark.parametrize("data", [b"", bytes(8), bytes(1)])
def test_detail_less_error_frame_is_faulty(data: bytes) -> None:
    state = decode_error_frame(0, data)
    assert state.faulty and not state.recovered


