"""The production-car estimator: fusion of the braked wheels, the robust reference with its
change-of-tyre detector, per-wheel factors, the plausibility guard, state migration and the
scoring against the simulator's truth.

The simulated drives here use seeds 2-9; ``docs/results/production.md`` uses 101 and up.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import can
import pytest

from service.config import ClassifierConfig, EstimatorConfig
from service.core.calibration import CalibrationBuffer
from service.core.classifier import FrictionClass
from service.core.estimator import FrictionEstimator
from service.core.fusion import WheelRatio, classify_vehicle, fuse, plausibility_problem
from service.core.maneuver import EndReason, ManeuverResult
from service.core.reference import TierReference, WheelFactors
from service.core.rls import SlopeEstimate
from service.io.config_file import load_config
from service.scoring import score
from service.sim.drive import Simulator
from service.sim.scenario import build_program
from service.startup import build_pipeline

REPO = Path(__file__).resolve().parents[1]


def _ratio(wheel: str, r: float, weight: float = 1.0) -> WheelRatio:
    return WheelRatio(wheel, 30.0 * r, 30.0, math.log(r), weight)  # type: ignore[arg-type]


def _result(wheel: str, k: float | None, demand: float = 0.45, unstable: bool = False,
            n: int = 120) -> ManeuverResult:
    fit = None if k is None else SlopeEstimate(k, 0.0, n, 0.35, True, 0.02)
    return ManeuverResult(
        wheel=wheel, t_start=0.0, t_end=3.0, demand=demand, k_cut=fit,  # type: ignore[arg-type]
        cut_points=(), k_light=None, unstable=unstable, n_points=n,
        end_reason=EndReason.RELEASED,
    )


# -- fusion -------------------------------------------------------------------------------------


def test_a_single_outlier_wheel_does_not_decide() -> None:
    # Three wheels say "dry" (ratio ≈ 1), one says "slippery" (0.7): the most cautious wheel
    # would call REDUCED; the fusion leaves the outlier out and stays HIGH.
    ratios = [_ratio("fl", 1.01), _ratio("fr", 0.99), _ratio("rl", 1.02), _ratio("rr", 0.70)]
    fused = fuse(ratios, 0.12, {})
    assert fused is not None
    assert fused.outliers == ("rr",) and set(fused.used) == {"fl", "fr", "rl"}
    assert fused.ratio == pytest.approx(math.exp((math.log(1.01) + math.log(0.99)
                                                  + math.log(1.02)) / 3))
    cfg = ClassifierConfig()
    results = [_result(w, 30.0) for w in ("fl", "fr", "rl", "rr")]
    est = classify_vehicle(results, 0.45, fused, None, 30.0, 30.0, 0.4, 0.25, False, cfg)
    assert est.friction_class is FrictionClass.HIGH and est.basis == "ratio"


def test_fusion_weights_wheels_by_fit_precision_but_no_wheel_outweighs_the_rest() -> None:
    a, b, c = _ratio("fl", 1.0, weight=1.5), _ratio("fr", 0.95, 1.0), _ratio("rl", 0.95, 1.0)
    fused = fuse([a, b, c], 0.5, {})
    assert fused is not None
    assert fused.ratio == pytest.approx(math.exp(2.0 / 3.5 * math.log(0.95)))
    # A very tight wheel is capped at half the weight: it cannot decide alone.
    tight = _ratio("fl", 1.15, weight=2500.0)
    others = [_ratio(w, 0.85, weight=345.0) for w in ("fr", "rl", "rr")]
    fused = fuse([tight, *others], 0.12, {})
    assert fused is not None and fused.outliers == ("fl",)
    fused = fuse([tight, *others], 1.0, {})
    assert fused is not None
    assert fused.ratio == pytest.approx(math.exp(0.5 * math.log(1.15) + 0.5 * math.log(0.85)))


def test_wheels_disagreeing_far_beyond_scatter_give_no_verdict() -> None:
    cfg = ClassifierConfig()
    # Two wheels: no majority can single one out, so both count and their spread decides.
    fused = fuse([_ratio("fl", 1.0), _ratio("fr", 0.6)], cfg.outlier_tolerance, {})
    assert fused is not None and fused.outliers == ()
    results = [_result("fl", 30.0), _result("fr", 18.0)]
    problem = plausibility_problem(results, (fused,), cfg)
    assert problem is not None and "disagree" in problem and "can.wheels" in problem
    est = classify_vehicle(results, 0.45, fused, None, 30.0, 30.0, 0.4, 0.25, False, cfg)
    assert est.friction_class is FrictionClass.NOT_AVAILABLE and not est.plausible


@pytest.mark.parametrize(("demand", "k", "word"), [(2.2, 30.0, "demand"), (0.5, 220.9, "slope")])
def test_impossible_demand_or_slope_is_implausible(demand: float, k: float, word: str) -> None:
    cfg = ClassifierConfig()
    results = [_result("fl", k, demand=demand)]
    problem = plausibility_problem(results, (), cfg)
    assert problem is not None and word in problem


def test_one_unstable_wheel_of_four_is_not_a_friction_limit() -> None:
    cfg = ClassifierConfig()
    results = [_result("fl", 30.0, unstable=True)] + [_result(w, 30.0) for w in ("fr", "rl")]
    fused = fuse([_ratio("fr", 1.0), _ratio("rl", 1.0)], 0.12, {})
    est = classify_vehicle(results, 0.45, fused, None, 30.0, 30.0, 0.4, 0.25, False, cfg)
    assert est.basis == "ratio"
    two = [_result("fl", 30.0, unstable=True), _result("fr", 30.0, unstable=True)]
    est = classify_vehicle(two, 0.45, None, None, 30.0, 30.0, 0.4, 0.25, False, cfg)
    assert (est.friction_class, est.basis) == (FrictionClass.REDUCED, "limit")


# -- reference ----------------------------------------------------------------------------------


def test_one_noisy_calibration_brake_moves_k_star_only_a_few_percent() -> None:
    ref = TierReference(10, 30.0)
    for k in (30.2, 29.8, 30.1, 29.9, 30.0, 30.3):
        ref.add(k)
    before = ref.k_star
    update = ref.add(30.0 * 0.85)  # a 15 % outlier (the earlier pooled buffer moved 15 %)
    assert not update.changed
    assert abs(ref.k_star / before - 1.0) < 0.02


def test_first_brakes_replace_a_wrong_factory_value() -> None:
    ref = TierReference(10, 30.0)
    for _ in range(3):
        ref.add(26.0)
    assert ref.k_star == pytest.approx(26.0, rel=1e-9)
    assert ref.reference.source == "adaptive"


def test_a_change_of_tyre_restarts_the_reference_within_two_brakes() -> None:
    ref = TierReference(10, 30.0)
    for i in range(8):
        ref.add(30.0 * (1.0 + 0.01 * ((-1) ** i)))
    before = ref.k_star
    # Two proven brakes at a soapy road's k (demand 0.6-0.7, below the HIGH bound): held out,
    # no restart: a lubricated brake never enters the calibration.
    assert not ref.add(21.0).changed and not ref.add(21.0).changed
    assert ref.k_star == pytest.approx(before, rel=1e-9) and ref.changes == 0
    # A softer tyre on a road proven above the HIGH bound: restarted on the second brake.
    ref = TierReference(10, 30.0)
    for i in range(8):
        ref.add(30.0 * (1.0 + 0.01 * ((-1) ** i)))
    changed_at = None
    for n in range(1, 5):
        if ref.add(21.0, certain=n == 1).changed:
            changed_at = n
            break
    assert changed_at == 2
    assert ref.k_star == pytest.approx(21.0, rel=1e-6)
    assert ref.changes == 1


def test_reference_follows_a_wearing_tyre_without_the_lag_of_a_mean() -> None:
    # k falls 0.5 % per brake; a proven brake every third brake; ten in the buffer.
    ref = TierReference(10, 30.0)
    truth = 0.0
    for i in range(0, 90, 3):
        truth = 30.0 * (1.0 - 0.005 * i)
        ref.add(truth, at=float(i))
    assert ref.k_star == pytest.approx(truth, rel=0.02)
    steady = TierReference(10, 30.0)
    for i in range(30):
        steady.add(30.0 * (1.0 + 0.01 * ((-1) ** i)), at=float(i))
    assert steady.k_star == pytest.approx(30.0, rel=0.005)


def test_the_drift_line_with_memory_is_not_biased_by_it() -> None:
    for rate in (0.002, 0.005):
        ref = TierReference(20, 30.0, memory=20.0)
        truth = 30.0
        for i in range(0, 120, 3):
            truth = 30.0 * math.exp(-rate * i)
            ref.add(truth, at=float(i))
        assert ref.k_star == pytest.approx(truth, rel=0.01), rate


def test_a_noisy_certain_brake_and_a_soapy_one_do_not_restart_the_reference() -> None:
    ref = TierReference(20, 36.0)
    for i in range(12):
        ref.add(36.0 * (1.0 + 0.005 * ((-1) ** i)))
    ref.add(36.0 * 0.89, certain=True)  # a noisy dry brake, 11 % low
    assert ref.in_doubt
    ref.add(31.0)  # a soapy brake that reached µcal
    assert ref.changes == 0
    assert ref.k_star == pytest.approx(36.0, rel=0.02)


def test_reference_round_trips_and_rejects_garbage() -> None:
    ref = TierReference(5, 30.0)
    for k in (28.0, 29.0, 30.0, 22.0):
        ref.add(k)
    other = TierReference(5, 30.0)
    other.load_json_dict(json.loads(json.dumps(ref.to_json_dict())))
    assert other.reference == ref.reference
    with pytest.raises(ValueError):
        other.load_json_dict({"values": [[0, 99.0]]})
    assert other.reference == ref.reference


def test_wheel_factors_learn_a_softer_rear_axle() -> None:
    factors = WheelFactors(["fl", "fr", "rl", "rr"], window=20, anchors=["fl", "fr"])
    for i in range(30):
        road = 30.0 * (0.75 if i % 3 == 0 else 1.0)  # any surface: the ratio is the same
        factors.update({"fl": road, "fr": road, "rl": 0.88 * road, "rr": 0.88 * road})
    rear_vs_front = factors.factor("rl") / factors.factor("fl")
    assert rear_vs_front == pytest.approx(0.88, rel=0.01)
    # The vehicle scale is the front axle's: its factors stay at 1, even when a maneuver
    # gives a fit for the front wheels only.
    factors.update({"fl": 31.0, "fr": 29.0})
    assert factors.offsets["fl"] + factors.offsets["fr"] == pytest.approx(0.0, abs=1e-9)
    assert factors.factor("fl") == pytest.approx(1.0, abs=0.01)


# -- state migration ----------------------------------------------------------------------------


def test_a_payload_without_a_brake_count_keeps_counting_from_its_newest_brake() -> None:
    cfg = EstimatorConfig()
    taps = [1.0 / 20 * ((19 - i) - 9.5) / 33.25 for i in range(40)]
    est = FrictionEstimator(cfg, taps=taps)
    for i in range(8):
        est.reference.add(30.0, at=20_000.0 + i)
    payload = est.calibration_payload()
    del payload["maneuvers"]
    other = FrictionEstimator(cfg, taps=taps)
    assert other.restore_calibration(payload) == ["no maneuver count stored"]
    assert other._maneuver_count >= 20_007
    other.reference.add(30.0, at=other._maneuver_count + 1)  # no overflow, no wrong weights
    assert other.reference.k_star == pytest.approx(30.0)


def test_format_1_state_is_migrated() -> None:
    cfg = EstimatorConfig()
    legacy = CalibrationBuffer(10, 30.0)
    for shift in (0.0, 0.001, -0.001):
        legacy.add([(-0.05 * i, -0.05 * i / 24.0 + shift) for i in range(1, 12)])
    est = FrictionEstimator(cfg, taps=[1.0 / 20 * ((19 - i) - 9.5) / 33.25 for i in range(40)])
    warnings = est.restore_calibration({"fl": legacy.to_json_dict()})
    assert len(warnings) == 1 and "migrated from format 1" in warnings[0]
    assert est.reference.k_star == pytest.approx(24.0, rel=0.01)
    assert est.calibration_payload()["calibration_format"] == 2


# -- whole drives -------------------------------------------------------------------------------


def _drive(name: str, n: int, seed: int) -> tuple[list[can.Message], list[dict[str, object]]]:
    program = build_program(name, n, seed)
    frames: list[can.Message] = []
    truth = Simulator(program, seed).run(frames.append)
    return frames, [m.to_json() for m in truth]


def _replay(frames: list[can.Message], config_path: Path, tmp: Path
            ) -> tuple[FrictionEstimator, list[dict[str, object]], list[can.Message]]:
    from service.replay import Replayer

    pipe = build_pipeline(load_config(config_path), config_path, use_state=False,
                          tap_cache_dir=tmp)
    replayer = Replayer(pipe.processor)
    published: list[can.Message] = []
    pipe.processor.process_all(frames, published.append)
    return pipe.processor.estimator, replayer.result.vehicle_events, published


def test_fourwheel_drive_has_no_dangerous_verdict_and_good_coverage(tmp_path: Path) -> None:
    frames, truth = _drive("fourwheel", 24, seed=3)
    _, events, _ = _replay(frames, REPO / "examples/four_wheel_braking.yaml", tmp_path)
    s = score(truth, events)
    assert s.dangerous == 0
    assert s.coverage is not None and s.coverage >= 0.8
    assert s.error_rate is not None and s.error_rate <= 0.35
    assert all(e["kind"] == "vehicle" for e in events) and len(events) >= 20


def test_a_wrong_configuration_gives_not_within_spec_and_never_adapts(tmp_path: Path) -> None:
    # The thesis's front-left configuration on a four-wheel-braked car: the "free" rear wheels
    # brake too, so slip is tiny and the front-left wheel carries all the force.
    frames, _ = _drive("fourwheel", 8, seed=4)
    est, events, published = _replay(frames, REPO / "config.yaml", tmp_path)
    implausible = [e for e in events if not e["plausible"]]
    assert implausible, "a configuration that does not fit the car must be noticed"
    assert all(e["friction_class"] == "not_available" for e in implausible)
    assert est.reference.reference.source == "factory"
    assert not any(e["calibration_admitted"] for e in implausible)
    qualifiers = {m.data[1] >> 4 & 0x3 for m in published if m.arbitration_id == 0x3E0}
    assert 2 in qualifiers  # NOT_WITHIN_SPEC


def test_replay_truth_scores_through_the_cli(tmp_path: Path) -> None:
    log, truth = tmp_path / "swap.log", tmp_path / "swap.json"
    run = [sys.executable, "-m", "service"]
    subprocess.run([*run, "simulate", "--scenario", "swap", "--maneuvers", "12", "--seed", "6",
                    "--out", str(log), "--truth", str(truth)], check=True, cwd=REPO,
                   capture_output=True)
    out = subprocess.run([*run, "replay", str(log), "--config", "examples/four_wheel_braking.yaml",
                          "--truth", str(truth), "--json", "--no-progress"], check=True,
                         cwd=REPO, capture_output=True, text=True)
    summary = json.loads(out.stdout)
    s = summary["truth"]
    assert s["maneuvers"] == 12 and len(s["per_maneuver"]) == 12
    assert s["dangerous"] == 0
    assert set(s["confusion"]) <= {"dry", "soapy"}
    assert len(s["wrong_after_change"]) == 1
    bad = tmp_path / "bad.json"
    bad.write_text('{"maneuvers": [{"t_start": "x"}]}')
    res = subprocess.run([*run, "replay", str(log), "--config", "examples/four_wheel_braking.yaml",
                          "--truth", str(bad), "--no-progress"], cwd=REPO, capture_output=True,
                         text=True)
    assert res.returncode == 65 and "not a truth file" in res.stderr


def test_scoring_counts_a_high_in_any_part_of_a_split_lubricated_maneuver() -> None:
    truth = [{"t_start": 0.0, "t_end": 3.0, "surface": "soapy", "lubricated": True,
              "mu_max": 0.5, "demand_reached": 0.4}]
    events = [
        {"kind": "vehicle", "t_start": 0.0, "t_end": 1.0, "friction_class": "high"},
        {"kind": "vehicle", "t_start": 1.2, "t_end": 3.2, "friction_class": "not_available"},
    ]
    s = score(truth, events)
    assert s.dangerous == 1 and s.split == 1 and s.spurious == 0


def test_a_withheld_ratio_still_counts_for_plausibility() -> None:
    # While k* is in doubt the ratio verdict is withheld, but wheels 87 % apart are still
    # implausible (and so never calibrate).
    cfg = ClassifierConfig()
    fused = fuse([_ratio("fl", 1.0), _ratio("fr", 16.0 / 30.0)], cfg.outlier_tolerance, {})
    results = [_result("fl", 30.0), _result("fr", 16.0)]
    est = classify_vehicle(results, 0.65, fused, None, 30.0, 30.0, 0.4, 0.25, False, cfg,
                           use_main=False)
    assert not est.plausible and est.problem_kind == "spread"
    ok = classify_vehicle([_result("fl", 30.0), _result("fr", 30.0)], 0.45,
                          fuse([_ratio("fl", 1.0), _ratio("fr", 1.0)], 0.12, {}), None, 30.0,
                          30.0, 0.4, 0.25, False, cfg, use_main=False)
    assert ok.plausible and ok.friction_class is FrictionClass.NOT_AVAILABLE


@pytest.mark.parametrize(("phase", "wheels", "setting"), [
    ("braking", "braked wheels", "braking.brake_share"),
    ("traction", "driven wheels", "vehicle.drive"),
])
def test_the_spread_problem_names_the_wheels_of_its_phase(phase: str, wheels: str,
                                                          setting: str) -> None:
    """Two wheels 43 % apart: the message says which wheels (braked or driven) and which
    setting shares the force between them."""
    from service.config import ClassifierConfig
    from service.core.fusion import SPREAD_PROBLEM, FusedRatio, plausibility_check

    fused = FusedRatio(ratio=1.0, used=("fl", "fr"), outliers=(), spread=math.log(1.43),
                       n_points=40)
    found = plausibility_check([], (fused, None), ClassifierConfig(), phase)
    assert found is not None
    kind, message = found
    assert kind == SPREAD_PROBLEM
    assert message.startswith(f"{wheels} disagree by 43 % in k") and setting in message
