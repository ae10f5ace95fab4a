"""One subprocess smoke test per command, and bad input: one line, exit code 2, nothing lost."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from eta_bench.agents import eta
from eta_bench.agents.models import n_params
from eta_bench.sim.camera import CameraConfig

ROOT = Path(__file__).resolve().parents[1]


def cli(*args):
    return subprocess.run([sys.executable, "-m", "eta_bench.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True)


def one_line_error(res, *needles):
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_scenarios_lists_types_and_suites_as_json():
    res = cli("scenarios", "--json")
    assert res.returncode == 0
    types = json.loads(res.stdout)
    assert len(types) == 44 and {"type", "abilities", "approximates"} <= set(types[0])
    assert {t["type"]: t["approximates"] for t in types}["ControlLoss"].startswith("the debris")
    res = cli("scenarios", "--suite", "smoke", "--json")
    routes = json.loads(res.stdout)
    assert res.returncode == 0 and {"route_id", "type"} <= set(routes[0]) and len(routes) >= 3


def test_fresh_suite_is_written_and_loads(tmp_path):
    out = tmp_path / "fresh.toml"
    res = cli("scenarios", "--fresh", 2, "--seed", 5, "--out", out)
    assert res.returncode == 0, res.stderr
    res = cli("scenarios", "--suite", out, "--json")
    routes = json.loads(res.stdout)
    assert res.returncode == 0 and len(routes) == 88 and routes[0]["route_id"] == "F0001"
    one_line_error(cli("scenarios", "--fresh", 2), "--out FILE.toml")
    one_line_error(cli("scenarios", "--fresh", 99, "--out", tmp_path / "x.toml"), "per_type")
    assert not (tmp_path / "x.toml").exists()


def test_preview_writes_a_picture(tmp_path):
    res = cli("scenarios", "--preview", "PedestrianCrossing", "--out", tmp_path / "p.png")
    assert res.returncode == 0, res.stderr
    import cv2

    img = cv2.imread(str(tmp_path / "p.png"))
    assert img.shape[0] >= 3 * 256 and img.shape[1] >= 512 + 256


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "cruise"
    res = cli("run", "--agent", "cruise", "--suite", "smoke", "--out", out, "--workers", "2")
    assert res.returncode == 0, res.stderr
    assert "route" in res.stderr  # the progress bar
    return out


def test_run_then_leaderboard_prints_both_tables(smoke_run, tmp_path):
    res = cli("leaderboard", smoke_run, "--plot", tmp_path / "ds.png")
    assert res.returncode == 0, res.stderr
    assert "Driving performance" in res.stdout and "Ability" in res.stdout and "cruise" in res.stdout
    assert (tmp_path / "ds.png").stat().st_size > 1000
    rows = json.loads(cli("leaderboard", smoke_run, "--format", "json").stdout)
    assert rows[0]["agent"] == "cruise" and rows[0]["n_routes"] == 5
    for fmt in ("csv", "latex"):
        assert cli("leaderboard", smoke_run, "--format", fmt).returncode == 0


def test_check_against_own_baseline_passes(smoke_run, tmp_path):
    base = tmp_path / "baseline.json"
    assert cli("check", "--results", smoke_run, "--baseline", base, "--write-baseline").returncode == 0
    res = cli("check", "--results", smoke_run, "--baseline", base)
    assert res.returncode == 0 and "PASS" in res.stdout


def test_check_same_as_compares_the_driving_of_two_runs(smoke_run, tmp_path):
    res = cli("check", "--results", smoke_run, "--same-as", smoke_run / "seed_0" / "results.json")
    assert res.returncode == 0 and "5 routes in both; driven differently: 0" in res.stdout
    data = json.loads((smoke_run / "seed_0" / "results.json").read_text())
    rec = data["_checkpoint"]["records"][1]
    # A status this record does not have (on world v2 cruise is blocked on smoke 0046).
    other = ("Completed", "Failed - Agent got blocked")
    rec["status"] = other[rec["status"] == other[0]]
    (tmp_path / "results.json").write_text(json.dumps(data))
    res = cli("check", "--results", smoke_run, "--same-as", tmp_path)
    assert res.returncode == 1 and f"driven differently: 1 ({rec['save_name']})" in res.stdout
    one_line_error(cli("check", "--results", smoke_run, "--same-as", tmp_path / "nope.json"), "nope.json")
    one_line_error(cli("check", "--results", smoke_run), "--baseline")
    one_line_error(cli("check", "--results", smoke_run, "--same-as", smoke_run, "--write-baseline"),
                   "--same-as")


def test_bench_sim_prints_the_figures():
    res = cli("bench", "sim", "--json", "--ticks", "60")
    assert res.returncode == 0, res.stderr
    figs = json.loads(res.stdout)
    for k in ("harness_ticks_per_s", "raw_ticks_per_s", "camera_ms", "highway_env_render_ms",
              "harness_without_physics_ticks_per_s", "physics_vs_without"):
        assert math.isfinite(figs[k]) and figs[k] > 0, k
    # The derived figures are the ratios of the measured ones (as rounded), of the ticks asked for,
    # at the camera's own size.
    assert figs["ticks"] == 60 and figs["vehicles"] >= 1
    assert figs["harness_vs_raw"] == pytest.approx(figs["harness_ticks_per_s"] / figs["raw_ticks_per_s"],
                                                   rel=0.01, abs=0.002)
    assert figs["camera_speedup_vs_highway_env_render"] == pytest.approx(
        figs["highway_env_render_ms"] / figs["camera_ms"], rel=0.01, abs=0.01)
    cam = CameraConfig()
    assert figs["camera_size"] == [cam.width, cam.height]


def test_bench_agents_prints_the_figures_side_by_side():
    res = cli("bench", "agents", "--json", "--ticks", "12", "--hz", "0", "--agents", "mlp,small-only")
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert [r["agent"] for r in rows] == ["mlp", "small-only"]
    for r in rows:
        assert 0 < r["latency_ms_median"] <= r["latency_ms_p95"], r
        assert r["mode"] == "sync" and r["large_encoder_frames_per_s"] is None  # neither has f_large
        # The parameter count is the variant's own model's.
        assert r["params"] == n_params(eta.build_model(eta.load_config(r["agent"]))), r["agent"]
    assert rows[0]["params"] != rows[1]["params"]
    table = cli("bench", "agents", "--ticks", "12", "--hz", "0", "--agents", "mlp")
    assert table.returncode == 0 and "latency_ms_median" in table.stdout and "mlp" in table.stdout
    one_line_error(cli("bench", "agents", "--agents", "mlp,nosuch"), "unknown variant 'nosuch'")


def test_unknown_agent(tmp_path):
    one_line_error(cli("run", "--agent", "nosuchagent", "--suite", "smoke", "--out", tmp_path / "x"),
                   "unknown agent 'nosuchagent'")


def test_agent_file_without_agent_class(tmp_path):
    f = tmp_path / "empty_agent.py"
    f.write_text("X = 1\n")
    one_line_error(cli("run", "--agent", f, "--suite", "smoke", "--out", tmp_path / "x"),
                   "empty_agent.py defines no agent class")


def test_missing_suite(tmp_path):
    one_line_error(cli("run", "--agent", "cruise", "--suite", "nosuite", "--out", tmp_path / "x"),
                   "suite not found: nosuite")


def test_corrupt_results_to_leaderboard_and_resume(tmp_path):
    bad = tmp_path / "r" / "results.json"
    bad.parent.mkdir()
    bad.write_text('{"_checkpoint": {"records": [')
    before = bad.read_bytes()
    one_line_error(cli("leaderboard", bad), "results.json")
    one_line_error(cli("run", "--agent", "cruise", "--suite", "smoke", "--out", bad.parent, "--resume"),
                   "results.json")
    assert bad.read_bytes() == before


def test_out_of_range_parameter_in_a_suite(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[[route]]\nroute_id = "9"\ntype = "Accident"\nparams = { distance = 999.0 }\n')
    one_line_error(cli("run", "--agent", "cruise", "--suite", f, "--out", tmp_path / "x"),
                   "s.toml: route 9: parameter 'distance'")
    assert not (tmp_path / "x").exists()


def test_bench2drive_merge_rules_give_the_leaderboard_numbers(smoke_run):
    """Our results file, scored by the suite-level rules of Bench2Drive's merge tool."""
    from eta_bench.leaderboard import b2d_merge_scores, load_rows
    from eta_bench.results import load_results

    data = load_results(smoke_run / "seed_0" / "results.json")
    merged = b2d_merge_scores(data, n_routes=5)
    # The merge tool by hand: sum of score_composed over the route count; success as defined.
    recs = data["_checkpoint"]["records"]
    ds = sum(r["scores"]["score_composed"] for r in recs) / 5
    ok = [r["status"] in ("Completed", "Perfect") and all(
        not v for k, v in r["infractions"].items() if k != "min_speed_infractions") for r in recs]
    (row,) = load_rows([smoke_run])
    assert merged["eval num"] == 5
    assert merged["driving score"] == pytest.approx(ds) == pytest.approx(row["driving_score"])
    assert 100.0 * merged["success rate"] == pytest.approx(100.0 * sum(ok) / 5)
    assert 100.0 * merged["success rate"] == pytest.approx(row["success_rate"])


@pytest.mark.slow
def test_bench_runs_times_unbatched_and_batched_runs_of_the_same_routes():
    res = cli("bench", "runs", "--agents", "mlp", "--suite", "smoke", "--routes", "2",
              "--workers", "1", "--batch", "2", "--json")
    assert res.returncode == 0, res.stderr
    (row,) = json.loads(res.stdout)
    assert row["agent"] == "mlp" and row["routes"] == 2 and row["batch"] == 2
    assert row["wall_s_unbatched"] > 0 and row["wall_s_batched"] > 0
    assert row["throughput_ratio"] == pytest.approx(row["wall_s_unbatched"] / row["wall_s_batched"])
    assert row["routes_driven_differently"] == 0
    one_line_error(cli("bench", "runs", "--batch", "1"), "--batch must be >= 2")
