"""Tests of the leaderboard: our files and Bench2Drive's own, tables, plot, merge-tool parity."""
import json
import warnings

import numpy as np
import pytest

from eta_bench import leaderboard as L
from eta_bench.metrics import tables as T
from eta_bench.record import TRACE_FIELDS, EpisodeLog, Event, EventKind, Termination
from eta_bench.results import ResultsFile

REQUIRED_KEYS = {"agent", "suite", "n_routes", "seeds", "driving_score", "success_rate",
                 "efficiency", "comfort", "comfort_mode", "latency_ms", "abilities"}
ABILITY_KEYS = {"Merging", "Overtaking", "Emergency_Brake", "Give_Way", "Traffic_Signs", "mean"}


def infr(**kw):
    return {**{k: [] for k in T.INFRACTION_KEYS}, **kw}


def b2d_record(i, rid, scenario, status, rc, ip, **infractions):
    """A record exactly as Bench2Drive's leaderboard writes it (no eta_bench fields)."""
    return {"index": i, "route_id": f"RouteScenario_{rid}_rep0", "scenario_name": scenario,
            "weather_id": 1, "save_name": f"RouteScenario_{rid}_rep0_Town03_{scenario}_1_x",
            "status": status, "num_infractions": sum(len(v) for v in infractions.values()),
            "infractions": infr(**infractions),
            "scores": {"score_route": rc, "score_penalty": ip, "score_composed": rc * ip},
            "meta": {"route_length": 200.0, "duration_game": 30.0, "duration_system": 90.0},
            "town_name": "Town03"}


B2D_FILE = {
    "_checkpoint": {"global_record": {}, "progress": [3, 3], "records": [
        b2d_record(0, 1711, "Accident_1", "Completed", 100.0, 1.0, min_speed_infractions=[
            "Average speed is 80.0% of the surrounding traffic's one"]),
        b2d_record(1, 1790, "HardBreakRoute_2", "Completed", 100.0, 0.6,
                   collisions_vehicle=["Agent collided against object with type=vehicle.a"]),
        b2d_record(2, 2084, "YieldToEmergencyVehicle_1", "Failed - Agent got blocked", 40.0,
                   1.0, vehicle_blocked=["Agent got blocked at (x=1, y=2, z=0)"]),
    ]},
    "entry_status": "Started", "eligible": False, "sensors": [], "values": [], "labels": [],
}


def write_b2d(tmp_path, name="uniad.json"):
    path = tmp_path / name
    path.write_text(json.dumps(B2D_FILE))
    return path


def test_bench2drive_file_scored_against_the_suite_count(tmp_path):
    # 3 records of a 5-route suite: DS = (100 + 60 + 40) / 5 = 40, SR = 1 / 5 = 20 %.
    path = write_b2d(tmp_path)
    with pytest.warns(UserWarning, match="2 route record"):
        rows = L.load_rows([path], n_routes=5)
    (row,) = rows
    assert row["missing_records"] == 2 and row["n_routes"] == 5
    assert (row["agent"], row["suite"], row["source"]) == ("uniad", "bench2drive220", "bench2drive")
    assert row["driving_score"] == pytest.approx(40.0)
    assert row["success_rate"] == pytest.approx(20.0)
    assert row["efficiency"] == pytest.approx(80.0)  # parsed from the only string
    assert row["comfort"] is None  # no metric_info.json beside it
    assert row["abilities"]["Overtaking"] == 100.0
    assert row["abilities"]["Emergency_Brake"] == 0.0
    assert row["abilities"]["Merging"] is None


def test_bench2drive_default_is_220_routes(tmp_path):
    with pytest.warns(UserWarning, match="217 route record"):
        (row,) = L.load_rows([write_b2d(tmp_path)])
    assert row["n_routes"] == 220 and row["driving_score"] == pytest.approx(200 / 220)


def test_merge_tool_rules_equal_the_leaderboard(tmp_path):
    path = write_b2d(tmp_path)
    merged = L.b2d_merge_scores(json.loads(path.read_text()), n_routes=5)
    assert merged == {"driving score": pytest.approx(40.0), "success rate": pytest.approx(0.2),
                      "eval num": 3}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (row,) = L.load_rows([path], n_routes=5)
    assert row["driving_score"] == pytest.approx(merged["driving score"])
    assert row["success_rate"] == pytest.approx(100 * merged["success rate"])


def test_metric_info_beside_a_bench2drive_file_is_rescored(tmp_path):
    path = write_b2d(tmp_path)
    rec = B2D_FILE["_checkpoint"]["records"][0]
    tick = {"acceleration": [0.0, 0.0, 0.0], "angular_velocity": [0.0, 0.0, 0.0],
            "forward_vector": [1.0, 0.0, 0.0], "right_vector": [0.0, 1.0, 0.0],
            "location": [0.0, 0.0, 0.0], "rotation": [0.0, 0.0, 0.0]}
    (tmp_path / rec["save_name"]).mkdir()
    (tmp_path / rec["save_name"] / "metric_info.json").write_text(
        json.dumps({str(i): tick for i in range(40)}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (row,) = L.load_rows([path], n_routes=3)
    assert row["comfort"] == 100.0 and row["comfort_mode"] == "b2d"


def make_log(route_id, stype, seed, collide=False, latency=50.0):
    n = 100
    tr = {k: np.zeros(n) for k in TRACE_FIELDS}
    tr["progress"] = np.arange(1.0, n + 1.0)
    tr["x"] = tr["progress"].copy()
    tr["speed"][:] = 10.0
    tr["traffic_speed"][:] = 10.0
    events = (Event(10, EventKind.COLLISION_VEHICLE, 10.0, 0.0),) if collide else ()
    return EpisodeLog(route_id=route_id, scenario_type=stype, scenario_index=1, town="T",
                      weather=0, seed=seed, agent="eta_async", route_length=100.0,
                      termination=Termination.REACHED, trace=tr, events=events,
                      extra={"latency": {"mean_ms": latency, "mode": "off"}})


def our_file(tmp_path, name="results.json"):
    """Two seeds of a two-route suite; seed 1 collides on route 2."""
    rf = ResultsFile.open(tmp_path / name, suite="dev", n_routes=2, n_seeds=2,
                          agent="eta_async")
    for k, seed in enumerate((0, 1)):
        rf.add(make_log("1", "Accident", seed, latency=40.0 + 20 * k), seed_index=k)
        rf.add(make_log("2", "HardBreakRoute", seed, collide=seed == 1), seed_index=k)
    return tmp_path / name


def test_rows_of_our_files_have_the_json_keys(tmp_path):
    rows = L.load_rows([our_file(tmp_path)])
    (row,) = rows
    assert REQUIRED_KEYS <= set(row) and set(row["abilities"]) == ABILITY_KEYS
    # Seed 0: DS 100, 100; seed 1: 100, 60 -> per-seed means 100 and 80 -> 90 +- 14.14.
    path = tmp_path / "results.json"
    assert row["seeds"] == 2 and row["seed_ids"] == [f"{path}#rep0", f"{path}#rep1"]
    assert row["driving_score"] == pytest.approx(90.0)
    assert row["std"]["driving_score"] == pytest.approx(np.std([100, 80], ddof=1))
    assert row["success_rate"] == pytest.approx(75.0)
    assert row["latency_ms"] == pytest.approx(50.0) and row["latency_mode"] == "off"
    assert row["abilities"]["Emergency_Brake"] == pytest.approx(50.0)
    assert row["comfort"] == 100.0 and row["missing_records"] == 0
    back = json.loads(L.format_table(rows, "json"))
    assert back[0]["driving_score"] == pytest.approx(90.0)
    assert all(0.0 <= back[0][k] <= 100.0 for k in ("driving_score", "success_rate", "comfort"))


def test_a_folder_is_read_and_other_json_skipped(tmp_path):
    our_file(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"fps": 20}))
    (row,) = L.load_rows(tmp_path)
    assert row["agent"] == "eta_async"


def test_tables_in_every_format(tmp_path):
    rows = L.load_rows([our_file(tmp_path)])
    md = L.format_table(rows, "md")
    assert "| Agent |" in md and "90.00 ± 14.14" in md and "E. Brake" in md
    assert "Comfort mode" in md and "Latency mode" in md
    latex = L.format_table(rows, "latex")
    assert latex.count(r"\begin{tabular}") == 2 and r"$\pm$" in latex
    csv_text = L.format_table(rows, "csv")
    head_main, *_ = csv_text.splitlines()
    assert head_main.startswith("agent,suite,seeds,driving_score,driving_score_std")
    assert "Traffic_Signs_std" in csv_text
    with pytest.raises(ValueError):
        L.format_table(rows, "html")


def test_missing_records_are_flagged_in_the_table(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = L.load_rows([write_b2d(tmp_path)], n_routes=5)
    assert "2 route record(s) missing" in L.format_table(rows, "md")


def test_plot_ds_vs_latency(tmp_path):
    rows = L.load_rows([our_file(tmp_path)])
    out = L.plot_ds_vs_latency(rows, tmp_path / "plots" / "ds_latency.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import cv2

    img = cv2.imread(str(out))
    assert img.shape == (540, 960, 3)  # 6.4 x 3.6 in at 150 dpi
    # The point is drawn in matplotlib's first colour (C0, RGB 31 119 180; BGR here), and a plot
    # of no rows has none of it.
    c0 = np.all(np.abs(img.astype(int) - (180, 119, 31)) < 30, axis=2)
    assert c0.sum() > 20
    empty = cv2.imread(str(L.plot_ds_vs_latency([], tmp_path / "empty.png")))
    assert np.all(np.abs(empty.astype(int) - (180, 119, 31)) < 30, axis=2).sum() == 0


def test_bench2drive_ability_script_quirks():
    # Two T_Junction routes: A succeeds, B fails at RC 60 past its junction (fraction 0.48).
    # Bench2Drive's script counts each Traffic_Signs route twice: A 2/2, B 1/2 -> 3/4 = 0.75.
    # The spec's rule (ours) credits both once: 2/2.
    a = b2d_record(0, 1, "T_Junction_1", "Completed", 100.0, 1.0)
    b = b2d_record(1, 2, "T_Junction_2", "Failed - Agent got blocked", 60.0, 1.0)
    # The misspelled stop-sign type counts for no ability in the script.
    c = b2d_record(2, 3, "VanillaNonSignalizedTurnEncounterStopsign_1", "Completed", 100.0, 1.0)
    data = {"_checkpoint": {"records": [a, b, c]}}
    res = L.b2d_ability_scores(data, junction_fractions={"1": 0.5, "2": 0.48, "3": 0.5})
    assert res["Traffic_Signs"] == pytest.approx(0.75)
    assert res["Merging"] is None and res["mean"] is None


def test_two_bench2drive_files_of_one_agent_are_two_seeds(tmp_path):
    paths = []
    for run in ("run1", "run2"):
        (tmp_path / run).mkdir()
        paths.append(write_b2d(tmp_path / run, "merged.json"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (row,) = L.load_rows(paths, n_routes=3, agents={str(p): "uniad" for p in paths})
        assert row["agent"] == "uniad" and row["seeds"] == 2
        assert row["std"]["driving_score"] == 0.0
        # Without names, generic file names take their folder's name: two agents.
        assert sorted(r["agent"] for r in L.load_rows(paths, n_routes=3)) == ["run1", "run2"]


def _as_world_1(path):
    """The file as the world before versions wrote it: no world_version anywhere."""
    data = json.loads(path.read_text())
    data["eta_bench"].pop("world_version")
    for r in data["_checkpoint"]["records"]:
        r["eta_bench"].pop("world_version")
    path.write_text(json.dumps(data))
    return path


def test_records_carry_the_world_version_and_old_ones_read_as_1(tmp_path):
    import eta_bench
    from eta_bench.results import load_results, record_world_version
    path = our_file(tmp_path)
    data = load_results(path)
    assert data["eta_bench"]["world_version"] == eta_bench.world_version == 2
    assert {record_world_version(r) for r in data["_checkpoint"]["records"]} == {2}
    log = make_log("1", "Accident", 0)
    assert log.world_version == 2
    assert EpisodeLog.from_dict(log.to_dict()).world_version == 2
    old = log.to_dict()
    old.pop("world_version")
    assert EpisodeLog.from_dict(old).world_version == 1
    _as_world_1(path)
    assert {record_world_version(r) for r in load_results(path)["_checkpoint"]["records"]} == {1}
    (row,) = L.load_rows([path])
    assert row["world_version"] == 1 and row["agent"] == "eta_async"


def test_leaderboard_refuses_mixed_world_versions_unless_asked(tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "new").mkdir()
    old = _as_world_1(our_file(tmp_path / "old"))
    new = our_file(tmp_path / "new")
    with pytest.raises(L.MixedWorldsError, match=r"world 1: eta_async; world 2: eta_async"):
        L.load_rows([old, new])
    rows = L.load_rows([old, new], mixed_versions=True)
    assert sorted(r["agent"] for r in rows) == ["eta_async [world 1]", "eta_async [world 2]"]
    assert sorted(r["world_version"] for r in rows) == [1, 2]
    # Bench2Drive's own files (CARLA) have no world version and go with either.
    with pytest.warns(UserWarning, match="missing"):  # 2 routes of 3 in each
        rows = L.load_rows([new, write_b2d(tmp_path)], n_routes=3)
    assert {r["agent"] for r in rows} == {"eta_async", "uniad"}


def test_cli_leaderboard_refuses_mixed_world_versions_in_one_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    (tmp_path / "old").mkdir()
    (tmp_path / "new").mkdir()
    old = _as_world_1(our_file(tmp_path / "old"))
    new = our_file(tmp_path / "new")
    root = Path(__file__).resolve().parents[1]

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "eta_bench.cli", "leaderboard", *map(str, args)],
                              cwd=root, capture_output=True, text=True)

    res = cli(old, new)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "--mixed-versions" in lines[0] and "world 1" in lines[0]
    res = cli(old, new, "--mixed-versions")
    assert res.returncode == 0, res.stderr
    assert "eta_async [world 1]" in res.stdout and "eta_async [world 2]" in res.stdout


def test_resuming_a_run_of_another_world_is_refused(tmp_path):
    from eta_bench.results import ResultsError
    path = _as_world_1(our_file(tmp_path))
    with pytest.raises(ResultsError, match="world version 1"):
        ResultsFile.open(path, suite="dev", n_routes=2, n_seeds=2, agent="eta_async")


def test_a_batched_run_says_so_and_has_no_latency_figure(tmp_path):
    import dataclasses

    rf = ResultsFile.open(tmp_path / "results.json", suite="dev", n_routes=2, agent="eta_async")
    for rid, stype in (("1", "Accident"), ("2", "HardBreakRoute")):
        log = make_log(rid, stype, 0)
        rf.add(dataclasses.replace(log, extra={"latency": {"mode": "off", "timing": "batched",
                                                           "batch": 4, "mean_ms": None}}))
    (row,) = L.load_rows([tmp_path / "results.json"])
    assert row["latency_mode"] == "off, batched" and row["latency_ms"] is None
    assert row["agent"] == "eta_async"  # the same row as an unbatched run of the agent
    assert "off, batched" in L.format_table([row], "md")
