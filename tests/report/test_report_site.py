"""The site's numbers against the leaderboard's, its pages, and bad input (one line, exit 2)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from eta_bench.leaderboard import load_rows
from eta_bench.metrics.comfort import trace_to_metric_info
from eta_bench.report.model import INCOMPLETE, differences, load_runs

from conftest import ROOT, WORLD_V1, cut


def cli(*args):
    return subprocess.run([sys.executable, "-m", "eta_bench.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True)


def test_runs_are_the_leaderboard_rows(two_runs):
    runs = load_runs([str(p) for p in two_runs])
    assert [r.row for r in runs] == load_rows([str(p) for p in two_runs])
    assert [len(r.routes) for r in runs] == [12, 12]


def test_ds_lost_adds_up_to_what_each_route_and_run_lost(two_runs):
    runs = load_runs([str(p) for p in two_runs])
    for run in runs:
        for r in run.routes:
            assert sum(r.ds_lost().values()) == pytest.approx(100.0 - r.ds, abs=0.05), r.route
        for what in ("kind", "type"):
            assert sum(run.lost_by(what).values()) == pytest.approx(
                100.0 - run.row["driving_score"], abs=0.05)
    lost = {r.route: r.ds_lost() for r in runs[0].routes}
    # Route 0001: completed (no incomplete part), two cones hit and one vehicle, penalty 0.2535
    # (with the min-speed strings, which cost nothing): the vehicle costs log(0.6) of the
    # log(0.65^2 * 0.6) that IP lost.
    assert INCOMPLETE not in lost["0001"]
    assert set(lost["0001"]) == {"collisions_layout", "collisions_vehicle"}
    share = np.log(0.6) / np.log(0.65 ** 2 * 0.6)
    assert lost["0001"]["collisions_vehicle"] == pytest.approx((100 - 25.35) * share, rel=1e-3)


def test_differences_are_status_changes_or_more_than_ten_points(two_runs):
    a, b = load_runs([str(p) for p in two_runs])
    diffs = differences(a, b)
    assert diffs
    for x, y in diffs:
        assert x.key == y.key
        assert x.status != y.status or abs(x.ds - y.ds) > 10
    same = {x.key for x, _ in diffs}
    for r in a.routes:
        if r.key not in same:
            other = next(o for o in b.routes if o.key == r.key)
            assert r.status == other.status and abs(r.ds - other.ds) <= 10


def test_site_pages(site, two_runs):
    index = (site / "index.html").read_text(encoding="utf-8")
    assert index.count('<tr class="row">') == 4  # two runs, in the driving and the ability table
    assert (site / "ds_vs_latency.svg").is_file() and (site / "compare_0_1.html").is_file()
    assert "http" not in index.replace("http://www.w3.org", "")  # offline: nothing fetched
    run0 = (site / "run0" / "index.html").read_text(encoding="utf-8")
    assert run0.count('<tr class="row"') == 12
    page = site / "run0" / "route_RouteScenario_0001_rep0_urban_Accident_0_2.html"
    text = page.read_text(encoding="utf-8")
    assert "type=accident and id=4" in text
    assert "eta-bench run --agent cruise --suite bench2drive220 --routes 0001" in text
    assert (site / "run0" / "route_RouteScenario_0001_rep0_urban_Accident_0_2_bev.svg").is_file()


def test_trajectory_and_speed_come_from_metric_info(two_runs, tmp_path):
    from eta_bench.report.site import build_site

    res = cut(WORLD_V1 / "cruise_bench2drive220" / "results.json", tmp_path / "run", n=2)
    rec = json.loads((res / "results.json").read_text())["_checkpoint"]["records"][0]
    t = np.arange(40) / 20.0
    trace = {"x": 3.0 * t, "y": np.zeros_like(t), "yaw": np.zeros_like(t), "ax": np.zeros_like(t),
             "ay": np.zeros_like(t), "yaw_rate": np.zeros_like(t)}
    (res / rec["save_name"]).mkdir()
    (res / rec["save_name"] / "metric_info.json").write_text(json.dumps(trace_to_metric_info(trace)))
    run = load_runs([str(res)])[0]
    x, y = run.routes[0].trajectory()
    assert np.allclose(np.hypot(np.diff(x), np.diff(y)) * 20, 3.0)
    site = build_site([str(res)], tmp_path / "site")
    assert (site / "run0" / f"route_{rec['save_name']}_speed.svg").is_file()
    assert not (site / "run0" / f"route_{run.routes[1].record['save_name']}_speed.svg").exists()


def one_line_error(res, needle):
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr


def test_missing_folder(tmp_path):
    one_line_error(cli("report", tmp_path / "nothere", "--out", tmp_path / "site"),
                   f"results not found: {tmp_path / 'nothere'}")
    assert not (tmp_path / "site").exists()


def test_corrupt_results(tmp_path):
    bad = tmp_path / "r" / "results.json"
    bad.parent.mkdir()
    bad.write_text('{"_checkpoint": {"records": [')
    one_line_error(cli("report", bad.parent, "--out", tmp_path / "site"), str(bad))
    assert not (tmp_path / "site").exists()


def test_worlds_are_not_mixed_unless_asked(tmp_path):
    src = WORLD_V1 / "cruise_bench2drive220" / "results.json"
    a, b = cut(src, tmp_path / "w1", n=3), cut(src, tmp_path / "w2", n=3, world=2)
    one_line_error(cli("report", a, b, "--out", tmp_path / "site"), "different world versions")
    res = cli("report", a, b, "--out", tmp_path / "site", "--mixed-versions")
    assert res.returncode == 0, res.stderr
    index = (tmp_path / "site" / "index.html").read_text(encoding="utf-8")
    assert "cruise [world 1]" in index and "cruise [world 2]" in index


@pytest.mark.slow
def test_serve_serves_the_site(tmp_path):
    import socket
    import time
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    src = cut(WORLD_V1 / "cruise_bench2drive220" / "results.json", tmp_path / "run", n=2)
    proc = subprocess.Popen([sys.executable, "-m", "eta_bench.cli", "report", src, "--out",
                             tmp_path / "site", "--serve", str(port)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/index.html", timeout=5) as r:
                    page = r.read().decode()
                break
            except OSError:
                assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
                time.sleep(0.5)
        assert page == (tmp_path / "site" / "index.html").read_text(encoding="utf-8")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/static/site.js", timeout=5) as r:
            assert b"makeSortable" in r.read()
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_seeds_in_separate_files_get_their_own_route_pages(tmp_path):
    from eta_bench.report.site import build_site

    src = WORLD_V1 / "cruise_bench2drive220" / "results.json"
    a, b = cut(src, tmp_path / "s0", n=3), cut(src, tmp_path / "s1", n=3)
    run, = load_runs([str(a), str(b)])
    assert run.row["seeds"] == 2 and len(run.routes) == 6
    assert len({r.page for r in run.routes}) == 6
    site = build_site([str(a), str(b)], tmp_path / "site")
    assert all((site / r.page).is_file() for r in run.routes)
    assert (site / "run0" / "index.html").read_text(encoding="utf-8").count('<tr class="row"') == 6


def test_a_run_folder_of_seed_files_makes_one_run_with_every_seed(tmp_path):
    """The per-seed layout: one row, each seed's routes, trajectories from each seed's folder."""
    from eta_bench.record import TRACE_FIELDS, EpisodeLog, Termination
    from eta_bench.report.site import build_site
    from eta_bench.results import RunResults

    rr = RunResults.open(tmp_path / "run", suite="dev", n_routes=2, n_seeds=2, agent="cruise")
    for k in range(2):
        for rid in ("1", "2"):
            tr = {f: np.zeros(60) for f in TRACE_FIELDS}
            tr["progress"] = tr["x"] = np.linspace(0.5, 30.0, 60) * (1 + k)
            tr["speed"][:] = tr["traffic_speed"][:] = 10.0
            rr.add(EpisodeLog(route_id=rid, scenario_type="Accident", scenario_index=0, town="urban",
                              weather=0, seed=10 * k + int(rid), agent="cruise", route_length=60.0,
                              termination=Termination.BLOCKED, trace=tr, events=()), seed_index=k)
    (run,) = load_runs([str(tmp_path / "run")])
    assert run.row["seeds"] == 2 and len(run.routes) == 4
    for r in run.routes:
        x, _ = r.trajectory()  # read from seed_<k>/<save_name>/metric_info.json
        assert r.metric_info_path().parent.parent.name == f"seed_{r.seed_index}"
        assert x[-1] == pytest.approx(30.0 * (1 + r.seed_index))
        assert r.video_path() == tmp_path / "run" / "videos" / f"{r.route}_rep{r.seed_index}.mp4"
    site = build_site([str(tmp_path / "run")], tmp_path / "site")
    assert len(list((site / "run0").glob("route_*.html"))) == 4
