"""CAN frames of the simulated car, encoded with the project DBC through cantools exactly as a
real ECU's frames are described: ``WheelSpeeds`` (10 ms), ``VehicleSpeed`` (20 ms, E2E CRC,
alive counter, qualifier), ``BrakeStatus`` (20 ms, E2E CRC, alive counter), and on a production
car ``VehicleAccel`` (10 ms), ``Powertrain`` (20 ms) and ``GnssSpeed`` (100 ms); on a fleet
car ``GnssPosition`` (100 ms)."""

from __future__ import annotations

import can
import cantools

from service.can.checksums import e2e_crc8
from service.can.database import PROJECT_DBC

KMH_PER_MPS = 3.6
SNA = "SNA"


class FrameBuilder:
    """Encodes the simulator's signals (physical values; ``"SNA"`` for not available)."""

    def __init__(self, channel: str = "can0") -> None:
        db = cantools.database.load_file(str(PROJECT_DBC))
        self._wheels = db.get_message_by_name("WheelSpeeds")
        self._speed = db.get_message_by_name("VehicleSpeed")
        self._brake = db.get_message_by_name("BrakeStatus")
        self._accel = db.get_message_by_name("VehicleAccel")
        self._powertrain = db.get_message_by_name("Powertrain")
        self._gnss = db.get_message_by_name("GnssSpeed")
        self._position = db.get_message_by_name("GnssPosition")
        self._speed_id = int(self._speed.dbc.attributes["E2EDataID"].value)
        self._brake_id = int(self._brake.dbc.attributes["E2EDataID"].value)
        self._speed_counter = 0
        self._brake_counter = 0
        self.channel = channel

    def _message(self, t: float, frame_id: int, data: bytes) -> can.Message:
        return can.Message(timestamp=t, arbitration_id=frame_id, is_extended_id=False,
                           data=data, channel=self.channel)

    def wheel_speeds(self, t: float, speeds: list[float | str]) -> can.Message:
        """``WheelSpeeds`` from fl, fr, rl, rr circumferential speeds, m/s (or ``"SNA"``)."""
        values = {}
        for name, v in zip(("WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR"),
                           speeds, strict=True):
            values[name] = SNA if isinstance(v, str) else min(max(v, 0.0), 180.0) * KMH_PER_MPS
        return self._message(t, self._wheels.frame_id, self._wheels.encode(values, strict=False))

    def vehicle_speed(self, t: float, v: float | str, qualifier: int = 0) -> can.Message:
        """``VehicleSpeed`` with its counter and CRC; ``v`` in m/s (or ``"SNA"``)."""
        data = bytearray(self._speed.encode({
            "VehicleSpeedCrc": 0,
            "VehicleSpeedCounter": self._speed_counter,
            "VehicleSpeedQualifier": qualifier,
            "VehicleSpeed": SNA if isinstance(v, str) else min(max(v, 0.0), 180.0) * KMH_PER_MPS,
        }, strict=False))
        self._speed_counter = (self._speed_counter + 1) % 15
        data[0] = e2e_crc8(self._speed.frame_id, data, 0, self._speed_id)
        return self._message(t, self._speed.frame_id, bytes(data))

    def brake_status(self, t: float, pressed: bool, pressure_bar: float, abs_active: bool
                     ) -> can.Message:
        """``BrakeStatus`` with its counter and CRC."""
        data = bytearray(self._brake.encode({
            "BrakeStatusCrc": 0,
            "BrakeStatusCounter": self._brake_counter,
            "BrakeSwitch": int(pressed),
            "AbsActive": int(abs_active),
            "BrakePressure": min(max(pressure_bar, 0.0), 409.0),
        }, strict=False))
        self._brake_counter = (self._brake_counter + 1) % 15
        data[0] = e2e_crc8(self._brake.frame_id, data, 0, self._brake_id)
        return self._message(t, self._brake.frame_id, bytes(data))

    def vehicle_accel(self, t: float, accel_mps2: float) -> can.Message:
        """``VehicleAccel``: the longitudinal accelerometer, m/s² forward positive."""
        data = self._accel.encode({"LongAccel": min(max(accel_mps2, -20.0), 20.0)},
                                  strict=False)
        return self._message(t, self._accel.frame_id, data)

    def powertrain(self, t: float, pedal_pct: float, torque_nm: float) -> can.Message:
        """``Powertrain``: accelerator pedal, %, and drive torque at the wheels, N·m."""
        data = self._powertrain.encode({
            "AccelPedal": min(max(pedal_pct, 0.0), 100.0),
            "DriveTorque": min(max(torque_nm, -10000.0), 10000.0),
        }, strict=False)
        return self._message(t, self._powertrain.frame_id, data)

    def gnss_speed(self, t: float, v_mps: float) -> can.Message:
        """``GnssSpeed``: speed over ground, m/s."""
        data = self._gnss.encode({"GnssSpeed": min(max(v_mps, 0.0), 655.0)}, strict=False)
        return self._message(t, self._gnss.frame_id, data)

    def gnss_position(self, t: float, lat_deg: float, lon_deg: float, fix: int) -> can.Message:
        """``GnssPosition``: WGS-84 degrees and the fix quality (0 none … 3 RTK)."""
        data = self._position.encode({"GnssLatitude": lat_deg, "GnssLongitude": lon_deg,
                                      "GnssFixQuality": fix}, strict=False)
        return self._message(t, self._position.frame_id, data)
