"""Tests of the regression check: baseline format, statistical tolerances, verdicts."""
import json
import math

import numpy as np
import pytest

from eta_bench import regress
from eta_bench.record import TRACE_FIELDS, EpisodeLog, Event, EventKind, Termination
from eta_bench.results import ResultsFile


def make_log(route_id, stype, seed, collide=False, blocked=False):
    n = 100
    tr = {k: np.zeros(n) for k in TRACE_FIELDS}
    tr["progress"] = np.arange(1.0, n + 1.0) * (0.5 if blocked else 1.0)
    tr["x"] = tr["progress"].copy()
    tr["speed"][:] = 10.0
    tr["traffic_speed"][:] = 10.0
    events = (Event(10, EventKind.COLLISION_VEHICLE, 10.0, 0.0),) if collide else ()
    return EpisodeLog(route_id=route_id, scenario_type=stype, scenario_index=1, town="T",
                      weather=0, seed=seed, agent="eta_base", route_length=100.0,
                      termination=Termination.BLOCKED if blocked else Termination.REACHED,
                      trace=tr, events=events)


def run(path, n_bad=0, seeds=(0,)):
    """10 Accident routes (Overtaking) and 4 HardBreakRoute; the first n_bad Accident
    routes collide (DS 60, not a success)."""
    rf = ResultsFile.open(path, suite="dev", n_routes=14, n_seeds=len(seeds), agent="eta_base")
    for k, seed in enumerate(seeds):
        for i in range(10):
            rf.add(make_log(f"{i}", "Accident", seed, collide=i < n_bad), seed_index=k)
        for i in range(4):
            rf.add(make_log(f"h{i}", "HardBreakRoute", seed), seed_index=k)
    return path


def test_wilson_interval_known_values():
    # 10/10: [0.7225, 1]; 5/10: [0.2366, 0.7634] (textbook values at 95 %).
    lo, hi = regress.wilson_interval(10, 10)
    assert round(lo, 4) == 0.7225 and hi == pytest.approx(1.0)
    lo, hi = regress.wilson_interval(5, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.2366, 0.7634)


def test_ability_tolerance_is_newcombes():
    # 10/10 vs 9/10: sqrt((1 - 0.72246)^2 + (0.98212 - 0.9)^2) = 0.28943 -> 28.94 points.
    assert regress.ability_tolerance(10, 10, 9, 10) == pytest.approx(28.94, abs=0.01)
    # More routes, tighter tolerance.
    assert regress.ability_tolerance(100, 100, 90, 100) < 10.0


def test_identical_results_pass(tmp_path):
    base = regress.make_baseline([run(tmp_path / "a.json")])
    ok, rows = regress.check([run(tmp_path / "b.json")], base)
    assert ok
    assert [r["metric"] for r in rows] == ["driving_score", "Overtaking", "Emergency_Brake"]
    assert all(r["verdict"] == "pass" and r["drop"] == 0 for r in rows)


def test_a_large_ability_drop_fails(tmp_path):
    base = regress.make_baseline([run(tmp_path / "a.json")])
    ok, rows = regress.check([run(tmp_path / "b.json", n_bad=8)], base)
    by = {r["metric"]: r for r in rows}
    assert not ok
    # Overtaking 10/10 -> 2/10: drop 80 points > tolerance.
    assert by["Overtaking"]["verdict"] == "FAIL" and by["Overtaking"]["drop"] == pytest.approx(80.0)
    assert by["Emergency_Brake"]["verdict"] == "pass"
    # DS 100 -> (2 x 100 + 8 x 60 + 4 x 100) / 14 = 77.14, a drop of 22.86. A single seed
    # with every route at 100: Wilson bound of 14/14, 100 x (1 - 0.7847) x sqrt(2) = 30.45.
    assert by["driving_score"]["now"] == pytest.approx(1080 / 14)
    assert by["driving_score"]["tolerance"] == pytest.approx(30.45, abs=0.01)
    assert by["driving_score"]["verdict"] == "pass"
    text = regress.format_check_table(rows)
    assert "FAIL" in text and "Overtaking" in text and "tolerance" in text.splitlines()[0]


def test_a_small_ability_drop_is_within_tolerance(tmp_path):
    base = regress.make_baseline([run(tmp_path / "a.json", n_bad=1)])
    ok, rows = regress.check([run(tmp_path / "b.json", n_bad=2)], base)
    by = {r["metric"]: r for r in rows}
    assert by["Overtaking"]["verdict"] == "pass"  # 9/10 -> 8/10 is chance
    assert by["Overtaking"]["tolerance"] > by["Overtaking"]["drop"] == pytest.approx(10.0)


def test_ds_tolerance_from_seeds_or_routes():
    one = {"n_routes": 16, "driving_score": {"per_seed": [50.0], "route_std": [20.0],
                                             "mean": 50.0, "std": 0.0}}
    now = {"driving_score": {"per_seed": [48.0]}}
    tol, method = regress.ds_tolerance(one, now)
    # t(0.975, 15) = 2.1314; SE 20 / 4 = 5; x sqrt(1 + 1) -> 15.07
    assert tol == pytest.approx(2.1314 * 5 * math.sqrt(2), abs=0.01) and "route SE" in method
    # Every route at the same score: no route spread, so the Wilson bound of the DS fraction.
    flat = {"n_routes": 44, "driving_score": {"per_seed": [100.0], "route_std": [0.0],
                                              "mean": 100.0, "std": 0.0}}
    tol, method = regress.ds_tolerance(flat, {"driving_score": {"per_seed": [99.0]}})
    lo, _ = regress.wilson_interval(44, 44)  # 44 / (44 + 1.96^2) = 0.9197
    assert lo == pytest.approx(44 / (44 + 1.959964 ** 2))
    assert tol == pytest.approx(100 * (1 - lo) * math.sqrt(2)) and "Wilson" in method
    assert 11.0 < tol < 12.0
    three = {"n_routes": 16, "driving_score": {"per_seed": [48.0, 50.0, 52.0],
                                               "route_std": [20.0] * 3, "mean": 50.0, "std": 2.0}}
    tol, method = regress.ds_tolerance(three, {"driving_score": {"per_seed": [1.0] * 3}})
    # t(0.975, 2) = 4.3027; 4.3027 x 2 x sqrt(2/3) = 7.03
    assert tol == pytest.approx(4.3027 * 2 * math.sqrt(2 / 3), abs=0.01) and "seed std" in method


def test_baseline_file_round_trip_and_missing_agent(tmp_path):
    base = regress.make_baseline([run(tmp_path / "a.json", seeds=(0, 1))])
    path = regress.save_baseline(base, tmp_path / "baseline" / "baseline.json")
    loaded = regress.load_baseline(path)
    entry = loaded["entries"][0]
    assert (entry["agent"], entry["suite"], entry["n_routes"]) == ("eta_base", "dev", 14)
    assert entry["abilities"]["Overtaking"] == {"k": 20, "n": 20, "per_seed": [[10, 10]] * 2,
                                                "score": 100.0}
    assert entry["driving_score"]["per_seed"] == [100.0, 100.0]
    ok, rows = regress.check([tmp_path / "a.json"], path)
    assert ok
    loaded["entries"][0]["agent"] = "ghost"
    ok, rows = regress.check([tmp_path / "a.json"], loaded)
    assert not ok and rows[0]["verdict"] == "MISSING"
    (tmp_path / "bad.json").write_text(json.dumps({"entries": []}))
    with pytest.raises(regress.BaselineError, match="bad.json"):
        regress.load_baseline(tmp_path / "bad.json")
