"""The runner: isolation of failing agents, workers equal serial, SIGKILL and resume, latency."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eta_bench.results import load_results, record_key
from eta_bench.runner import ControlDelay, RunConfig, delay_ticks, run, run_route
from eta_bench.scenarios.suites import load_suite

ROOT = Path(__file__).resolve().parents[1]
BAD_AGENTS = '''
import time
import numpy as np

class _Base:
    sensors = ()
    privileged = False
    def reset(self, route):
        self.t = 0
    def act(self, obs):
        self.t += 1
        if self.t > 5:
            return self.bad()
        return np.array([0.5, 0.0])

class Raises(_Base):
    entry_point = {which} == "raise"
    def bad(self):
        raise RuntimeError("boom")

class Nan(_Base):
    entry_point = {which} == "nan"
    def bad(self):
        return np.array([np.nan, 0.0])

class OutOfRange(_Base):
    entry_point = {which} == "range"
    def bad(self):
        return np.array([3.0, 0.0])

class Hangs(_Base):
    entry_point = {which} == "hang"
    def bad(self):
        time.sleep(3600)
'''


def _records_by_key(path):
    return {record_key(r): r for r in load_results(path)["_checkpoint"]["records"]}


def _scores(rec):
    eta = rec["eta_bench"]
    return (rec["status"], rec["scores"], rec["infractions"], eta["efficiency_checkpoints"],
            eta["comfort_b2d"], eta["ticks"])


@pytest.mark.parametrize("which", ["raise", "nan", "range", "hang"])
def test_a_failing_agent_gets_agent_crashed_and_the_run_goes_on(tmp_path, which):
    agent = tmp_path / f"bad_{which}.py"
    agent.write_text(BAD_AGENTS.format(which=repr(which)))
    routes = tuple(r.route_id for r in load_suite("smoke").routes[:2])
    s = run(RunConfig(agent=str(agent), suite="smoke", routes=routes, out=str(tmp_path / "o"),
                      route_timeout=4.0, progress=False))
    recs = load_results(s.results)["_checkpoint"]["records"]
    assert len(recs) == 2
    assert [r["status"] for r in recs] == ["Failed - Agent crashed"] * 2, [r["eta_bench"]["detail"] for r in recs]
    if which != "hang":
        detail = recs[0]["eta_bench"]["detail"]
        assert {"raise": "boom", "nan": "non-finite", "range": "out-of-range"}[which] in detail


@pytest.mark.slow  # cruise is pinned by the obstacles of these routes until the tick cap
def test_workers_give_the_same_results_as_serial(tmp_path):
    routes = tuple(r.route_id for r in load_suite("mini").routes[:6])
    a = run(RunConfig(agent="cruise", suite="mini", routes=routes, out=str(tmp_path / "w1"),
                      workers=1, progress=False))
    b = run(RunConfig(agent="cruise", suite="mini", routes=routes, out=str(tmp_path / "w2"),
                      workers=2, progress=False))
    ra, rb = _records_by_key(a.results), _records_by_key(b.results)
    assert len(ra) == 6 and ra.keys() == rb.keys()
    for k in ra:
        assert _scores(ra[k]) == _scores(rb[k])
    assert a.driving_score == b.driving_score


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "eta_bench.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, **kw)


COUNTING_AGENT = str(ROOT / "tests" / "resume_agent.py")
KILL_ROUTES = ("0146", "0196", "0086", "0046")  # smoke: the routes cruise ends soonest (0001: tick cap)


def _resets(path) -> list[str]:
    """Route ids the counting agent was reset for, in order (one line per reset)."""
    return [line.split()[0] for line in Path(path).read_text().splitlines()] if Path(path).exists() else []


def _wait_for(cond, what, proc, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        assert proc.poll() is None, f"the run ended before {what}"
        time.sleep(0.05)
    raise AssertionError(f"no {what} within {timeout:.0f} s")


def _n_records(path) -> int:
    try:
        return len(load_results(path)["_checkpoint"]["records"])
    except Exception:  # not written yet
        return 0


def _fingerprints(out) -> dict:
    from eta_bench.runner import load_log

    return {p.name: load_log(p).fingerprint() for p in sorted((Path(out) / "logs").glob("*.json.gz"))}


@pytest.mark.slow
def test_sigkill_then_resume_drives_only_the_unfinished_routes(tmp_path):
    base = ["run", "--agent", COUNTING_AGENT, "--suite", "smoke", "--routes", ",".join(KILL_ROUTES),
            "--workers", "2", "--quiet"]
    ref = _cli(*base, "--out", str(tmp_path / "ref"), env={**os.environ, "ETA_TEST_RESETS": str(tmp_path / "ref.txt")})
    assert ref.returncode == 0, ref.stderr
    reference = _records_by_key(tmp_path / "ref")
    assert len(reference) == len(KILL_ROUTES)

    out, killed_log = tmp_path / "killed", tmp_path / "killed.txt"
    # Each worker drives one route, then stops at its next reset: 2 records on disk, 2 to go.
    p = subprocess.Popen([sys.executable, "-m", "eta_bench.cli", *base, "--out", str(out)], cwd=ROOT,
                         start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         env={**os.environ, "ETA_TEST_RESETS": str(killed_log), "ETA_TEST_HOLD": "1"})
    try:
        _wait_for(lambda: _n_records(out) == 2 and len(_resets(killed_log)) == 4,
                  "2 records and 4 resets", p)
    finally:
        os.killpg(p.pid, signal.SIGKILL)  # the runner and its workers, at once
        p.wait()
    partial = load_results(out)  # whole and valid after the kill
    finished = {r["route_id"].split("_")[1] for r in partial["_checkpoint"]["records"]}
    assert len(finished) == 2 and partial["_checkpoint"]["progress"] == [2, len(KILL_ROUTES)]

    resumed_log = tmp_path / "resumed.txt"
    res = _cli(*base, "--out", str(out), "--resume", env={**os.environ, "ETA_TEST_RESETS": str(resumed_log)})
    assert res.returncode == 0, res.stderr
    again = _resets(resumed_log)
    # Finished routes are not driven again; each unfinished one exactly once.
    assert sorted(again) == sorted(set(KILL_ROUTES) - finished)
    got = _records_by_key(out)
    assert got.keys() == reference.keys()
    for k in got:
        assert _scores(got[k]) == _scores(reference[k])
    assert _fingerprints(out) == _fingerprints(tmp_path / "ref")
    assert len(_fingerprints(out)) == len(KILL_ROUTES)
    assert not list(out.glob("**/*.tmp"))


def test_resume_with_more_seeds_adds_the_missing_ones_only(tmp_path):
    out, counts = str(tmp_path / "r"), tmp_path / "resets.txt"
    env = {**os.environ, "ETA_TEST_RESETS": str(counts)}
    base = ("run", "--agent", COUNTING_AGENT, "--suite", "smoke", "--routes", "0046", "--quiet", "--out", out)
    one = _cli(*base, env=env)
    assert one.returncode == 0, one.stderr
    first = _records_by_key(tmp_path / "r")
    assert _resets(counts) == ["0046"]
    more = _cli(*base, "--seeds", "3", "--resume", env=env)
    assert more.returncode == 0, more.stderr
    assert _resets(counts) == ["0046"] * 3  # seeds 1 and 2 only, not seed 0 again
    data = load_results(tmp_path / "r")
    got = _records_by_key(tmp_path / "r")
    assert len(got) == 3 and data["eta_bench"]["n_seeds"] == 3
    assert all(_scores(got[k]) == _scores(v) for k, v in first.items())  # rep 0 kept as it was
    fewer = _cli(*base, "--seeds", "2", "--resume", env=env)
    assert fewer.returncode == 2 and "--seeds >= 3" in fewer.stderr and len(fewer.stderr.strip().splitlines()) == 1
    same = _cli(*base, "--seeds", "3", "--resume", env=env)  # nothing left to drive
    assert same.returncode == 0 and _resets(counts) == ["0046"] * 3


def test_latency_delays_controls_by_the_right_number_of_ticks():
    assert delay_ticks(50.0) == 1 and delay_ticks(102.0) == 3 and delay_ticks(120.0) == 3
    assert delay_ticks(0.0) == 0 and delay_ticks(49.0) == 1
    d = ControlDelay()
    applied = [d.push(k * 0.05, 120.0, np.array([k, 0.0]))[0] for k in range(10)]
    # The control computed at tick k applies from tick k + 3; before that the initial zero holds.
    assert applied == [0, 0, 0, 0, 1, 2, 3, 4, 5, 6]


class _StepAgent:
    """Full throttle from tick 10: shows when the control takes effect."""

    name, sensors, privileged = "step", (), False

    def reset(self, route):
        self.t = 0

    def act(self, obs):
        self.t += 1
        return np.array([1.0 if self.t > 10 else 0.0, 0.0])


@pytest.mark.parametrize("latency,ticks", [("off", 0), ("50", 1), ("102", 3), ("120", 3)])
def test_latency_aware_run_applies_controls_late(latency, ticks):
    route = load_suite("smoke").routes[0]
    log = run_route(_StepAgent(), route, latency=latency)
    applied = log.trace["cmd_acc"]
    assert np.flatnonzero(applied > 0.5)[0] == 10 + ticks
    assert log.extra["latency"]["mode"] == latency


def test_example_agent_file_runs(tmp_path):
    s = run(RunConfig(agent=str(ROOT / "examples" / "minimal_agent.py"), suite="smoke",
                      routes=("0146",), out=str(tmp_path / "ex"),
                      progress=False))
    rec = load_results(s.results)["_checkpoint"]["records"][0]
    assert rec["eta_bench"]["agent"] == "minimal"
    assert rec["scores"]["score_route"] > 20.0


def test_video_is_written(tmp_path):
    s = run(RunConfig(agent="cruise", suite="smoke", routes=("0146",),
                      out=str(tmp_path / "v"), video=True, progress=False))
    videos = list(Path(s.out).glob("videos/*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 10_000
    import cv2

    cap = cv2.VideoCapture(str(videos[0]))
    ok, frame = cap.read()
    assert ok and frame.shape[0] >= 256 and frame.mean() > 10


def test_existing_results_are_not_overwritten_without_resume(tmp_path):
    from eta_bench.runner import RunError

    cfg = RunConfig(agent="cruise", suite="smoke", routes=("0146",), out=str(tmp_path / "x"),
                    progress=False)
    run(cfg)
    before = (tmp_path / "x" / "seed_0" / "results.json").read_bytes()
    with pytest.raises(RunError, match="exists: pass --resume"):
        run(cfg)
    assert (tmp_path / "x" / "seed_0" / "results.json").read_bytes() == before

