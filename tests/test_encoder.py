"""The one ``RoadFriction`` encoder (``service.can.encoder``): every frame valid for cantools,
the counter, the float limits, and what a frame says for each qualifier.

Every expected value comes from an independent reference."""

from __future__ import annotations

import math
from functools import cache

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st
from reference_crc import ref_crc8

from conftest import FAST
from service.can.database import PROJECT_DBC
from service.can.encoder import FrameContent, RoadFrictionEncoder, frame_content
from service.can.mapping import build_output_spec
from service.config import Config
from service.core.classifier import Basis, FrictionClass
from service.core.estimator import Verdict
from service.core.fusion import VehicleEstimate
from service.core.qualifier import Qualifier

# -- 8. encoder -----------------------------------------------------------------------------------


@cache
def output_db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(PROJECT_DBC))


@cache
def encoder_spec():  # type: ignore[no-untyped-def]
    return build_output_spec(Config())


def new_encoder() -> RoadFrictionEncoder:
    return RoadFrictionEncoder(encoder_spec())


VALUE_FIELDS = {  # FrameContent field -> RoadFriction signal
    "k": "SlipSlope", "k_star": "ReferenceSlope", "demand": "FrictionDemand",
    "mu_lower_bound": "MuLowerBound", "age_s": "EstimateAge",
    "calibration_fill_pct": "CalibrationFill",
}


def sna_raw(sig: cantools.database.can.Signal) -> int:
    return next(int(r) for r, n in sig.choices.items() if str(n) == "SNA")


def check_frame(data: bytes, content: FrameContent, counter: int) -> None:
    """Every property of one encoded frame, judged by cantools and the DBC alone."""
    msg = output_db().get_message_by_name("RoadFriction")
    assert len(data) == msg.length == 8
    raw = msg.decode(data, decode_choices=False, scaling=False)
    msg.decode(data, decode_choices=False)  # no error
    for sig in msg.signals:
        value = raw[sig.name]
        lo = math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9)
        hi = math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9)
        sna = sna_raw(sig) if sig.choices and "SNA" in {str(n) for n in sig.choices.values()} \
            else None
        assert lo <= value <= hi or value == sna, (sig.name, value)
    assert raw["RoadFrictionCounter"] == counter
    assert raw["FrictionQualifier"] == int(content.qualifier)
    assert raw["FrictionClass"] == int(content.friction_class)
    data_id = msg.dbc.attributes["E2EDataID"].value
    assert data_id == 0x3E0
    crc_sig = msg.get_signal_by_name("RoadFrictionCrc")
    assert crc_sig.byte_order == "little_endian" and crc_sig.length == 8
    crc_byte = crc_sig.start // 8
    body = bytes([data_id & 0xFF, data_id >> 8]) + data[:crc_byte] + data[crc_byte + 1:]
    assert data[crc_byte] == ref_crc8(body, 0x1D, 0xFF, 0xFF)
    for field, name in VALUE_FIELDS.items():
        sig = msg.get_signal_by_name(name)
        value = getattr(content, field)
        if value is None or not math.isfinite(value):
            assert raw[name] == sna_raw(sig), (field, value)
            continue
        phys = raw[name] * sig.scale + sig.offset
        if value <= sig.minimum:
            assert phys == pytest.approx(sig.minimum), (field, value)
        elif value >= sig.maximum:
            # saturated at the largest raw value inside [min|max]
            assert sig.maximum - sig.scale < phys <= sig.maximum + 1e-9, (field, value)
        else:
            assert abs(phys - value) <= sig.scale / 2 + 1e-9, (field, value)


# Values up to 1e300 here; the float limits have their own test below.
values = st.one_of(
    st.none(),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e300, 5e-324]),
    st.floats(-1e300, 1e300, allow_nan=False),
    st.floats(-10.0, 700.0, allow_nan=False),
)
contents = st.builds(
    FrameContent,
    friction_class=st.sampled_from(list(FrictionClass)),
    qualifier=st.sampled_from(list(Qualifier)),
    k=values, k_star=values, demand=values, mu_lower_bound=values, age_s=values,
    calibration_fill_pct=values,
)


@FAST
@given(st.lists(contents, min_size=1, max_size=20))
def test_encoder_frames_are_always_valid(batch: list[FrameContent]) -> None:
    enc = new_encoder()
    for i, content in enumerate(batch):
        check_frame(enc.encode(content), content, i % 15)


def test_encoder_counter_steps_and_wraps() -> None:
    enc = new_encoder()
    content = frame_content(None, Qualifier.NO_DATA)
    msg = output_db().get_message_by_name("RoadFriction")
    counters = [msg.decode(enc.encode(content), decode_choices=False)["RoadFrictionCounter"]
                for _ in range(40)]
    assert counters == [i % 15 for i in range(40)]


def test_encoder_message_is_a_python_can_frame() -> None:
    frame = new_encoder().message(12.5, frame_content(None, Qualifier.NO_DATA), "vcan0")
    assert frame.arbitration_id == 0x3E0 and not frame.is_extended_id
    assert frame.timestamp == 12.5 and frame.dlc == 8 and frame.channel == "vcan0"


@pytest.mark.parametrize("value", [1.7976931348623157e308, -1.7976931348623157e308, 1e308])
def test_encoder_clamps_the_largest_finite_floats(value: float) -> None:
    content = FrameContent(FrictionClass.HIGH, Qualifier.OK, value, value, value, value, value,
                           value)
    check_frame(new_encoder().encode(content), content, 0)


def make_verdict(cls: FrictionClass = FrictionClass.HIGH) -> Verdict:
    est = VehicleEstimate(friction_class=cls, basis=Basis.RATIO, mu_cut=0.4, ratio=29.0 / 30.0,
                          k=29.0, k_star=30.0, demand=0.45, wheels=("fl",), outliers=(),
                          plausible=True, problem=None, problem_kind=None, unstable_wheels=(),
                          n_points=40, t_start=1.0, t_end=3.0)
    return Verdict(t_s=10.0, friction_class=cls, estimate=est, k_star=30.0,
                   k_star_source="factory", demand=0.45, mu_lower_bound=0.45, age_s=7.0,
                   calibration_fill=0.3, inputs_ok=True)


def decode_physical(content: FrameContent) -> dict[str, float]:
    data = new_encoder().encode(content)
    check_frame(data, content, 0)
    return output_db().get_message_by_name("RoadFriction").decode(data, decode_choices=False)


def test_frame_content_no_data_without_verdict() -> None:
    content = frame_content(None, Qualifier.NO_DATA)
    assert content.friction_class is FrictionClass.NOT_AVAILABLE
    assert content.qualifier is Qualifier.NO_DATA
    raw = output_db().get_message_by_name("RoadFriction").decode(
        new_encoder().encode(content), decode_choices=False, scaling=False)
    msg = output_db().get_message_by_name("RoadFriction")
    for name in VALUE_FIELDS.values():
        assert raw[name] == sna_raw(msg.get_signal_by_name(name)), name
    assert raw["FrictionClass"] == 0 and raw["FrictionQualifier"] == 1


def test_frame_content_no_data_with_verdict_keeps_state_signals() -> None:
    content = frame_content(make_verdict(), Qualifier.NO_DATA)
    assert content.friction_class is FrictionClass.NOT_AVAILABLE
    assert (content.k, content.demand, content.mu_lower_bound, content.age_s) == (None,) * 4
    phys = decode_physical(content)
    assert phys["ReferenceSlope"] == pytest.approx(30.0)
    assert phys["CalibrationFill"] == pytest.approx(30.0)


def test_frame_content_faulty_is_class_error() -> None:
    for verdict in (None, make_verdict()):
        content = frame_content(verdict, Qualifier.FAULTY)
        assert content.friction_class is FrictionClass.ERROR
        assert content.qualifier is Qualifier.FAULTY
        assert (content.k, content.demand, content.mu_lower_bound, content.age_s) == (None,) * 4
        raw = output_db().get_message_by_name("RoadFriction").decode(
            new_encoder().encode(content), decode_choices=False, scaling=False)
        assert raw["FrictionClass"] == 4 and raw["FrictionQualifier"] == 3


@pytest.mark.parametrize("qualifier", [Qualifier.OK, Qualifier.NOT_WITHIN_SPEC])
def test_frame_content_with_estimate(qualifier: Qualifier) -> None:
    content = frame_content(make_verdict(), qualifier)
    assert content.friction_class is FrictionClass.HIGH and content.qualifier is qualifier
    phys = decode_physical(content)
    assert phys["SlipSlope"] == pytest.approx(29.0)
    assert phys["FrictionDemand"] == pytest.approx(0.45)
    assert phys["MuLowerBound"] == pytest.approx(0.45)
    assert phys["EstimateAge"] == pytest.approx(5.0)  # 7 s in 5 s steps
    assert phys["CalibrationFill"] == pytest.approx(30.0)


