"""CAN controller error frames (``linux/can/error.h``): python-can delivers them with
``is_error_frame`` set but does not decode them. Only the controller states matter here:
error-passive and bus-off make the output qualifier FAULTY; "restarted" and "back to
error-active" end that state.
"""

from __future__ import annotations

from dataclasses import dataclass

CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


@dataclass(frozen=True, slots=True)
class ErrorState:
    """What one error frame says about the controller."""

    bus_off: bool
    error_passive: bool
    warning: bool
    recovered: bool

    @property
    def faulty(self) -> bool:
        """The controller cannot be trusted to carry frames."""
        return self.bus_off or self.error_passive


def decode_error_frame(can_id: int, data: bytes | bytearray) -> ErrorState:
    """Decode an error frame's class bits (``can_id``) and controller status (``data[1]``).

    A frame without details (class bits and data all zero: read back from a format that keeps
    no class, ASC, BLF, or a candump ``20000080#`` that python-can's writer makes of every error
    frame) counts as a bus error: faulty. Candump lines keep the class and the data
    (``service.io.can_log`` builds the frame as the daemon's socket delivers it).
    """
    ctrl = data[1] if len(data) > 1 else 0
    has_details = bool(can_id & 0x1FFFFFFF) or any(data)
    if not has_details:
        return ErrorState(bus_off=False, error_passive=True, warning=False, recovered=False)
    crtl_class = bool(can_id & CAN_ERR_CRTL)
    return ErrorState(
        bus_off=bool(can_id & CAN_ERR_BUSOFF),
        error_passive=crtl_class and bool(ctrl & (CAN_ERR_CRTL_RX_PASSIVE |
                                                  CAN_ERR_CRTL_TX_PASSIVE)),
        warning=crtl_class and bool(ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)),
        recovered=bool(can_id & CAN_ERR_RESTARTED) or (crtl_class and bool(
            ctrl & CAN_ERR_CRTL_ACTIVE)),
    )
