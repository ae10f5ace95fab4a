"""Tests of the leaderboard-format results file: records, atomic writes, resume, errors."""
import dataclasses
import json
import math
import os

import numpy as np
import pytest

from eta_bench import results as R
from eta_bench.metrics import tables as T
from eta_bench.record import DT, TRACE_FIELDS, EpisodeLog, Event, EventKind, Termination


def make_log(route_id="7", seed=11, n=200, length=100.0, termination=Termination.REACHED,
             events=(), yaw_rate=0.0, stype="Accident"):
    tr = {k: np.zeros(n) for k in TRACE_FIELDS}
    tr["progress"] = np.linspace(0.5, length, n)
    tr["x"] = tr["progress"].copy()
    tr["speed"][:] = 10.0
    tr["traffic_speed"][:] = 10.0
    tr["yaw_rate"][:] = yaw_rate
    return EpisodeLog(route_id=route_id, scenario_type=stype, scenario_index=2,
                      town="Town05", weather=3, seed=seed, agent="expert",
                      route_length=length, termination=termination, trace=tr,
                      events=tuple(events), junction_progress=30.0, duration_system=1.5,
                      extra={"latency_ms": 12.5, "latency_mode": "off"})


def test_record_has_the_leaderboard_structure():
    rec = R.make_record(make_log(events=[Event(5, EventKind.COLLISION_VEHICLE, 1.0, 2.0)]),
                        seed_index=2)
    assert rec["route_id"] == "RouteScenario_7_rep2"
    assert rec["scenario_name"] == "Accident_2"
    assert (rec["town_name"], rec["weather_id"]) == ("Town05", 3)
    assert rec["save_name"] == "RouteScenario_7_rep2_Town05_Accident_2_3"
    assert list(rec["infractions"]) == list(T.INFRACTION_KEYS)
    assert all(isinstance(v, list) for v in rec["infractions"].values())
    assert rec["scores"] == {"score_route": 100.0, "score_penalty": 0.6, "score_composed": 60.0}
    assert rec["meta"] == {"route_length": 100.0, "duration_game": round(200 * DT, 3),
                           "duration_system": 1.5}
    assert rec["status"] == "Completed"
    assert rec["num_infractions"] == sum(len(v) for v in rec["infractions"].values())
    eta = rec["eta_bench"]
    assert (eta["seed"], eta["seed_index"], eta["route"], eta["agent"]) == (11, 2, "7", "expert")
    assert eta["efficiency_checkpoints"] and eta["efficiency"] == 100.0
    assert eta["junction_progress"] == 30.0 and eta["success"] is False
    assert eta["latency"] == {"mean_ms": 12.5, "mode": "off"}
    json.dumps(rec, allow_nan=False)  # plain JSON


def test_stood_at_end_is_the_last_standing_stretch():
    log = make_log(n=200)
    assert R.make_record(log)["eta_bench"]["stood_at_end_s"] == 0.0  # moving to the end
    log.trace["speed"][50:80] = 0.0  # a wait on the way does not count
    log.trace["speed"][150:] = 0.05  # standing for its last 50 ticks
    assert R.make_record(log)["eta_bench"]["stood_at_end_s"] == round(50 * DT, 3)
    log.trace["speed"][:] = 0.0
    assert R.make_record(log)["eta_bench"]["stood_at_end_s"] == round(200 * DT, 3)


def test_round_trip_resume_and_replace(tmp_path):
    path = tmp_path / "run" / "results.json"
    rf = R.ResultsFile.open(path, suite="dev", n_routes=2, n_seeds=1, agent="expert",
                            config={"fps": 20})
    rf.add(make_log("7"))
    rf.add(make_log("8", termination=Termination.BLOCKED))
    again = R.ResultsFile.open(path, suite="dev", n_routes=2, agent="expert",
                               config={"fps": 20})
    assert again.records == rf.records
    assert again.done_keys() == {("7", 11), ("8", 11)}
    assert again.data["_checkpoint"]["progress"] == [2, 2]
    assert again.data["entry_status"] == "Finished" and again.data["eligible"] is True
    # The same (route, seed) replaces its record instead of adding one.
    again.add(make_log("8"))
    assert len(again.records) == 2
    assert [r["status"] for r in again.records] == ["Completed", "Completed"]
    assert [r["index"] for r in again.records] == [0, 1]
    on_disk = R.load_results(path)
    assert on_disk["_checkpoint"]["global_record"]["scores_mean"]["score_composed"] == 100.0
    assert on_disk["eta_bench"]["suite"] == "dev" and on_disk["eta_bench"]["config"] == {"fps": 20}
    assert len(on_disk["values"]) == len(on_disk["labels"]) == 15


def test_atomic_write_leaves_no_temp_file(tmp_path, monkeypatch):
    path = tmp_path / "results.json"
    rf = R.ResultsFile.open(path, suite="dev", n_routes=3)
    rf.add(make_log("1"))
    rf.add(make_log("2"))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["results.json", R.make_record(make_log("1"))["save_name"],
         R.make_record(make_log("2"))["save_name"]])
    before = path.read_text()

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(R.os, "replace", broken_replace)
    with pytest.raises(OSError):
        rf.add(make_log("3"))
    assert path.read_text() == before  # the old file is intact
    assert not [p for p in tmp_path.rglob("*.tmp")]


def test_metric_info_is_written_per_route(tmp_path):
    rf = R.ResultsFile.open(tmp_path / "results.json", suite="dev", n_routes=1)
    rec = rf.add(make_log(yaw_rate=0.5, n=30))
    info = json.loads((tmp_path / rec["save_name"] / "metric_info.json").read_text())
    assert sorted(info, key=int) == [str(i) for i in range(30)]
    tick = info["4"]
    assert set(tick) == {"acceleration", "angular_velocity", "forward_vector", "right_vector",
                         "location", "rotation"}
    assert tick["angular_velocity"][2] == pytest.approx(math.degrees(0.5))  # deg/s as CARLA
    assert tick["forward_vector"] == [1.0, 0.0, 0.0]
    assert json.dumps(tick["right_vector"]) == "[0.0, 1.0, 0.0]"
    assert len(tick["rotation"]) == 3  # [roll, pitch, yaw] in degrees


def test_corrupt_file_names_the_path(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text('{"_checkpoint": {"records": [')
    with pytest.raises(R.ResultsError, match="broken.json: not valid JSON") as e:
        R.load_results(bad)
    assert "\n" not in str(e.value)
    wrong = tmp_path / "wrong.json"
    wrong.write_text("[1, 2]")
    with pytest.raises(R.ResultsError, match="wrong.json: not a results file"):
        R.load_results(wrong)
    rec_bad = tmp_path / "rec.json"
    rec_bad.write_text(json.dumps({"_checkpoint": {"records": [{"route_id": "x", "status": "P"}]}}))
    with pytest.raises(R.ResultsError, match=r"rec.json: record 0 \(x\) lacks numeric scores"):
        R.load_results(rec_bad)
    with pytest.raises(R.ResultsError, match="missing.json: cannot be read"):
        R.load_results(tmp_path / "missing.json")
    with pytest.raises(R.ResultsError, match="broken.json"):
        R.ResultsFile.open(bad, suite="dev", n_routes=1)


def test_resume_refuses_another_run(tmp_path):
    path = tmp_path / "results.json"
    R.ResultsFile.open(path, suite="dev", n_routes=2, agent="expert")
    with pytest.raises(R.ResultsError, match="another suite"):
        R.ResultsFile.open(path, suite="bench2drive220", n_routes=2)
    with pytest.raises(R.ResultsError, match="another agent"):
        R.ResultsFile.open(path, suite="dev", n_routes=2, agent="eta_base")


def test_global_record_as_the_leaderboard_computes_it():
    # Two of three planned routes: DS 100 and 50; means over 3 (absent = 0), std divides by
    # N - 1 = 2 but sums only present records: mean 50 -> sqrt((50^2 + 0^2) / 2) = 35.355.
    a = R.make_record(make_log("1"))
    b = R.make_record(make_log("2", events=[Event(3, EventKind.COLLISION_PEDESTRIAN, 0, 0)]))
    gr = R.global_record([a, b], total_routes=3)
    assert gr["scores_mean"]["score_composed"] == pytest.approx(50.0)
    assert gr["scores_std_dev"]["score_composed"] == pytest.approx(35.355)
    # 2 x 100 m at RC 100 = 0.2 km; one pedestrian collision -> 5 per km.
    assert gr["infractions"]["collisions_pedestrian"] == pytest.approx(5.0)
    assert gr["status"] == "Completed" and gr["meta"]["total_length"] == 200.0


def test_simulation_crash_marks_the_entry_crashed(tmp_path):
    rf = R.ResultsFile.open(tmp_path / "results.json", suite="dev", n_routes=1)
    rf.add(make_log(termination=Termination.SIMULATION_CRASHED, n=10))
    assert rf.data["entry_status"] == "Crashed" and rf.data["eligible"] is False
    exc = rf.data["_checkpoint"]["global_record"]["meta"]["exceptions"]
    assert exc == [["RouteScenario_7_rep0", 0, "Failed - Simulation crashed"]]


def test_agent_setup_failure_is_a_record(tmp_path):
    empty = EpisodeLog(route_id="9", scenario_type="Accident", scenario_index=1, town="T",
                       weather=0, seed=1, agent="broken", route_length=80.0,
                       termination=Termination.AGENT_SETUP_FAILED,
                       trace={k: np.zeros(0) for k in TRACE_FIELDS})
    rf = R.ResultsFile.open(tmp_path / "results.json", suite="dev", n_routes=1)
    rec = rf.add(empty)
    assert rec["status"] == "Failed - Agent couldn't be set up"
    assert rec["scores"]["score_composed"] == 0.0
    assert rec["eta_bench"]["comfort_b2d"] is None
    assert os.path.exists(tmp_path / rec["save_name"] / "metric_info.json")


def _file(*logs):
    data = R.new_results(suite="dev", n_routes=len(logs), agent="expert")
    for log in logs:
        data = R.add_record(data, R.make_record(log))
    return data


def test_driving_differences_ignore_timings_and_catch_driving():
    a = _file(make_log("7"), make_log("8"))
    timed = make_log("7")
    timed = dataclasses.replace(timed, duration_system=9.9, agent="other",
                                extra={"latency_ms": 99.0, "latency_mode": "off"})
    crashed = make_log("8", events=[Event(5, EventKind.COLLISION_VEHICLE, 1.0, 2.0)])
    b = _file(timed, crashed, make_log("9"))
    n, differ = R.driving_differences(a, b)
    assert n == 2  # route 9 is in one file only
    assert differ == [R.make_record(crashed)["save_name"]]
    assert R.driving_differences(a, a) == (2, [])


# --- the run folder: one CARLA results file per seed ------------------------------------------------

def _seed_run(out, n_seeds=2):
    """Three routes x n_seeds: seed 1 collides on route 2, route 3 is blocked in every seed."""
    rr = R.RunResults.open(out, suite="dev", n_routes=3, n_seeds=n_seeds, agent="expert",
                           extra={"latency_mode": "off"})
    for k in range(n_seeds):
        hit = (Event(50, EventKind.COLLISION_VEHICLE, 25.0, 0.0),) if k == 1 else ()
        rr.add(make_log("1", seed=100 + k), seed_index=k)
        rr.add(make_log("2", seed=200 + k, events=hit, stype="HardBreakRoute"), seed_index=k)
        rr.add(make_log("3", seed=300 + k, n=100, termination=Termination.BLOCKED,
                        stype="ParkingExit"), seed_index=k)
    return rr


def _merge_route_json(folder, n_routes):
    """Bench2Drive's tools/merge_route_json.py, its way: every *.json of the folder (but
    merged.json) holds records of one run, each counted as one route of n_routes."""
    records = []
    for f in sorted(folder.glob("*.json")):
        if f.name != "merged.json":
            records += json.loads(f.read_text())["_checkpoint"]["records"]
    ok = [r["status"] in ("Completed", "Perfect") and all(
        not v for k, v in r["infractions"].items() if k != "min_speed_infractions") for r in records]
    return {"driving score": sum(r["scores"]["score_composed"] for r in records) / n_routes,
            "success rate": sum(ok) / n_routes, "eval num": len(records)}


def test_each_seed_is_a_whole_carla_run_and_the_summary_sits_beside(tmp_path):
    _seed_run(tmp_path / "run")
    files = R.seed_files(tmp_path / "run")
    assert [f.parent.name for f in files] == ["seed_0", "seed_1"]
    for k, f in enumerate(files):
        data = json.loads(f.read_text())
        recs = data["_checkpoint"]["records"]
        assert [r["route_id"] for r in recs] == [f"RouteScenario_{i}_rep{k}" for i in "123"]
        assert [r["index"] for r in recs] == [0, 1, 2]
        assert data["_checkpoint"]["progress"] == [3, 3]
        assert data["entry_status"] == "Finished" and data["eligible"] is True
        gr = data["_checkpoint"]["global_record"]
        ds = [r["scores"]["score_composed"] for r in recs]
        assert gr["scores_mean"]["score_composed"] == pytest.approx(sum(ds) / 3, abs=1e-3)
        assert data["eta_bench"]["seed_index"] == k and data["eta_bench"]["n_seeds"] == 1
        assert data["eta_bench"]["latency_mode"] == "off"
        for r in recs:  # each seed's comfort logs in its own folder, where Bench2Drive looks
            assert (f.parent / r["save_name"] / R.METRIC_INFO_NAME).is_file()
        assert [p.name for p in f.parent.glob("*.json")] == ["results.json"]
    summary = json.loads((tmp_path / "run" / R.SUMMARY_NAME).read_text())
    assert "_checkpoint" not in summary  # not a results file: the leaderboard skips it
    meta = summary["eta_bench"]
    assert meta["n_seeds"] == 2 and [s["results"] for s in meta["seeds"]] == \
        ["seed_0/results.json", "seed_1/results.json"]
    seed_ds = [s["driving_score"] for s in meta["seeds"]]
    assert seed_ds[0] > seed_ds[1]  # the collision of seed 1
    assert meta["driving_score"]["mean"] == pytest.approx(np.mean(seed_ds))
    assert meta["driving_score"]["std"] == pytest.approx(np.std(seed_ds, ddof=1))


def test_bench2drive_merge_of_one_seed_folder_gives_that_seeds_ds_and_sr(tmp_path):
    from eta_bench import leaderboard as L

    run = tmp_path / "run"
    _seed_run(run)
    (group,) = L.load_groups([run])
    ours = list(L.group_scores(group).values())  # per seed, in seed order
    assert len(ours) == 2
    for k, score in enumerate(ours):
        merged = _merge_route_json(run / f"seed_{k}", n_routes=3)
        assert merged["eval num"] == 3
        assert merged["driving score"] == pytest.approx(score.driving_score)
        assert 100.0 * merged["success rate"] == pytest.approx(score.success_rate)
    assert ours[0].driving_score != ours[1].driving_score
    # The one-file layout of the same run, given to the merge tool, counts 6 records as routes.
    one = tmp_path / "one"
    one.mkdir()
    (one / "results.json").write_text(json.dumps(R.load_run(run)))
    wrong = _merge_route_json(one, n_routes=3)
    assert wrong["eval num"] == 6
    assert wrong["driving score"] == pytest.approx(ours[0].driving_score + ours[1].driving_score)


def test_a_seed_folder_read_as_bench2drive_output_gives_that_seeds_row(tmp_path):
    """Records only (no eta_bench blocks), efficiency from the min-speed strings, comfort from
    metric_info.json beside the file: what Bench2Drive's efficiency/smoothness tool reads."""
    from eta_bench import leaderboard as L

    run = tmp_path / "run"
    _seed_run(run)
    ours = {}
    (row,) = L.load_rows([run])
    for k in range(2):
        seed = run / f"seed_{k}"
        (mine,) = L.load_rows([seed / "results.json"])
        data = json.loads((seed / "results.json").read_text())
        data.pop("eta_bench")
        for r in data["_checkpoint"]["records"]:
            r.pop("eta_bench")
        (seed / "b2d.json").write_text(json.dumps(data))
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            (theirs,) = L.load_rows([seed / "b2d.json"], n_routes=3)
        assert theirs["source"] == "bench2drive" and mine["seeds"] == 1
        for key in ("driving_score", "success_rate", "efficiency", "comfort"):
            assert theirs[key] == pytest.approx(mine[key]), key
        ours[k] = mine
    assert row["seeds"] == 2
    assert row["driving_score"] == pytest.approx(np.mean([ours[k]["driving_score"] for k in ours]))


def test_a_run_folder_reads_as_one_document_in_either_layout(tmp_path):
    run = tmp_path / "run"
    rr = _seed_run(run)
    doc = R.load_results(run)
    assert len(doc["_checkpoint"]["records"]) == 6 and doc["eta_bench"]["n_seeds"] == 2
    one = tmp_path / "one"
    one.mkdir()
    (one / "results.json").write_text(json.dumps(doc))
    assert R.driving_differences(R.load_results(one), R.load_results(run)) == (6, [])
    assert R.done_keys(doc) == rr.done_keys()
    with pytest.raises(R.ResultsError, match="no results here"):
        R.load_results(tmp_path)


def test_resume_of_a_run_folder_keeps_its_records_and_grows_seeds(tmp_path):
    run = tmp_path / "run"
    before = _seed_run(run).done_keys()
    again = R.RunResults.open(run, suite="dev", n_routes=3, n_seeds=3, agent="expert")
    assert again.done_keys() == before and len(again.files) == 3
    assert R.seed_files(run)[2].parent.name == "seed_2"
    assert json.loads((run / R.SUMMARY_NAME).read_text())["eta_bench"]["n_seeds"] == 3
    with pytest.raises(R.ResultsError, match="another agent"):
        R.RunResults.open(run, suite="dev", n_routes=3, n_seeds=2, agent="cruise")


def test_a_one_file_run_is_read_but_not_resumed(tmp_path):
    one = tmp_path / "one"
    one.mkdir()
    (one / "results.json").write_text(json.dumps(R.load_run(_seed_run(tmp_path / "run").out)))
    with pytest.raises(R.ResultsError, match="one-file layout"):
        R.RunResults.open(one, suite="dev", n_routes=3, n_seeds=2, agent="expert")
