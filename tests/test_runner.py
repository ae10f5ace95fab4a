"""The runner: isolation of failing agents, workers equal serial, SIGKILL and resume, latency."""
from __future__ import annotations

import dataclasses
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
from eta_bench.runner import ControlDelay, RunConfig, RunError, delay_ticks, run, run_route
from eta_bench.record import Termination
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


def test_in_a_batch_a_routes_wall_clock_limit_grows_with_the_batch(tmp_path):
    """B routes a tick take up to B times a route's wall time: the limit is --route-timeout x B."""
    agent = tmp_path / "bad_hang.py"
    agent.write_text(BAD_AGENTS.format(which=repr("hang")))
    routes = tuple(r.route_id for r in load_suite("smoke").routes[:2])
    s = run(RunConfig(agent=str(agent), suite="smoke", routes=routes, out=str(tmp_path / "o"),
                      route_timeout=2.0, batch=2, progress=False))
    recs = load_results(s.results)["_checkpoint"]["records"]
    assert [r["status"] for r in recs] == ["Failed - Agent crashed"] * 2
    for r in recs:
        assert "limit of 4 s (2 s a route, 2 routes a tick)" in r["eta_bench"]["detail"]


@pytest.mark.slow  # cruise is pinned by the obstacles of these routes until the tick cap
def test_workers_give_the_same_results_as_serial(tmp_path):
    routes = KILL_ROUTES  # the four smoke routes cruise ends soonest
    a = run(RunConfig(agent="cruise", suite="smoke", routes=routes, out=str(tmp_path / "w1"),
                      workers=1, progress=False))
    b = run(RunConfig(agent="cruise", suite="smoke", routes=routes, out=str(tmp_path / "w2"),
                      workers=2, progress=False))
    ra, rb = _records_by_key(a.results), _records_by_key(b.results)
    assert len(ra) == 4 and ra.keys() == rb.keys()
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


# --- lockstep batches (--batch B) ----------------------------------------------------------------

ONE_ROUTE_FAILS = '''
import numpy as np
from eta_bench.agents.cruise import CruiseAgent

class FailsOn0086(CruiseAgent):
    """Cruise, but act() raises on route 0086 after 5 ticks; no act_batch: the runner's fallback."""
    name = "fails-on-0086"
    def reset(self, route):
        super().reset(route)
        self.route, self.t = route.route_id, 0
    def act(self, obs):
        self.t += 1
        if self.route == "0086" and self.t > 5:
            raise RuntimeError("boom on 0086")
        return super().act(obs)
'''

SHORT_ROUTES = ("0146", "0196", "0086")  # smoke: routes cruise ends soonest


def _driving(rec):
    eta = {k: v for k, v in rec["eta_bench"].items() if k not in ("latency", "version")}
    meta = {k: v for k, v in rec["meta"].items() if k != "duration_system"}
    return rec["status"], rec["scores"], rec["infractions"], meta, eta


def test_latency_measured_with_a_batch_is_refused_in_one_line(tmp_path):
    res = _cli("run", "--agent", "cruise", "--suite", "smoke", "--batch", "2", "--latency", "measured",
               "--out", str(tmp_path / "x"))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert "--latency measured" in lines[0] and "--batch" in lines[0]
    assert not (tmp_path / "x").exists()
    with pytest.raises(RunError, match="--batch must be >= 1"):
        RunConfig(agent="cruise", suite="smoke", out="x", batch=0)


def test_without_batch_a_run_takes_the_agents_default_and_measured_latency_takes_one(tmp_path):
    from eta_bench.agents.eta import DEFAULT_BATCH

    def batch(agent, **kw):
        return RunConfig(agent=agent, suite="smoke", out="x", **kw).batch

    assert batch("async") == DEFAULT_BATCH["async"] and batch("base") == DEFAULT_BATCH["sync"]
    assert batch("async-no-small") == DEFAULT_BATCH["async"] and batch("mlp") == DEFAULT_BATCH["mlp"]
    assert batch("gt-forecast") == DEFAULT_BATCH["sync"]  # f_large on the critical path
    assert batch("async", latency="measured") == 1 and batch("async", batch=3) == 3
    assert batch("expert") == 1 and batch("cruise") == 1
    plain, own = tmp_path / "plain.py", tmp_path / "own.py"
    plain.write_text(ONE_ROUTE_FAILS)
    own.write_text(ONE_ROUTE_FAILS.replace('name = "fails-on-0086"', 'name = "x"\n    default_batch = 6'))
    assert batch(str(plain)) == 1 and batch(str(own)) == 6
    with pytest.raises(ValueError, match="unknown agent 'nope'"):
        RunConfig(agent="nope", suite="smoke", out="x")


class _BatchAgent:
    """act_batch with per-slot state; slot results may be exceptions: raises for route 0086."""

    name, sensors, privileged = "batch-cruise", (), True  # as cruise

    def __init__(self):
        from eta_bench.agents.cruise import CruiseAgent

        self.inner, self.calls, self.sizes = {}, 0, []
        self._make = CruiseAgent

    def reset(self, route):  # pragma: no cover - the batch path uses reset_slot
        raise AssertionError("a batched agent is reset per slot")

    def act(self, obs):  # pragma: no cover
        raise AssertionError("a batched agent is called per batch")

    def reset_slot(self, slot, route):
        self.inner[slot] = (route.route_id, self._make(), [0])
        self.inner[slot][1].reset(route)

    def act_batch(self, observations, slots):
        self.calls += 1
        self.sizes.append(len(slots))
        out = []
        for o, s in zip(observations, slots):
            rid, agent, t = self.inner[s]
            t[0] += 1
            out.append(RuntimeError("boom on 0086") if rid == "0086" and t[0] > 5 else agent.act(o))
        return out


def test_act_batch_is_called_once_a_tick_and_a_failing_slot_costs_its_route_only():
    from eta_bench.runner import Lockstep, drive_batched

    suite = load_suite("smoke")
    routes = [r for r in suite.routes if r.route_id in SHORT_ROUTES]
    agent = _BatchAgent()
    lock = Lockstep(lambda: agent, batch=2)
    logs = dict(drive_batched(lock, [(r.route_id, r, 0, None) for r in routes]))
    assert logs.keys() == set(SHORT_ROUTES)
    assert logs["0086"].termination == Termination.AGENT_CRASHED
    assert "boom on 0086" in logs["0086"].detail
    assert max(agent.sizes) == 2 and agent.calls == sum(1 for _ in agent.sizes)
    from eta_bench.agents.cruise import CruiseAgent

    for r in routes:
        if r.route_id != "0086":  # the others drove as unbatched
            ref = run_route(CruiseAgent(), r)
            assert dataclasses.replace(logs[r.route_id], agent="cruise").fingerprint() == ref.fingerprint()
            assert logs[r.route_id].extra["latency"]["timing"] == "batched"
            assert logs[r.route_id].extra["latency"]["mean_ms"] is None  # no agent latency


@pytest.mark.slow
def test_a_user_agent_without_act_batch_runs_batched_and_one_crash_costs_one_route(tmp_path):
    agent = tmp_path / "fails.py"
    agent.write_text(ONE_ROUTE_FAILS)
    base = ("run", "--agent", str(agent), "--suite", "smoke", "--routes", ",".join(SHORT_ROUTES),
            "--quiet")
    one = _cli(*base, "--out", str(tmp_path / "b1"))
    three = _cli(*base, "--out", str(tmp_path / "b3"), "--batch", "3", "--workers", "1")
    assert one.returncode == 0 and three.returncode == 0, three.stderr
    ra, rb = _records_by_key(tmp_path / "b1"), _records_by_key(tmp_path / "b3")
    assert ra.keys() == rb.keys() and len(ra) == 3
    crashed = [k for k, r in rb.items() if r["status"] == "Failed - Agent crashed"]
    assert [k[0] for k in crashed] == ["0086"] and "boom on 0086" in rb[crashed[0]]["eta_bench"]["detail"]
    for k in ra:
        assert _driving(ra[k]) == _driving(rb[k])
    same = _cli("check", "--results", str(tmp_path / "b3"), "--same-as", str(tmp_path / "b1"))
    assert same.returncode == 0 and "3 routes in both; driven differently: 0" in same.stdout
    meta = load_results(tmp_path / "b3")["eta_bench"]
    assert meta["batch"] == 3 and meta["latency_mode"] == "off"


@pytest.mark.slow
def test_batched_learned_agent_drives_the_smoke_suite_as_unbatched(tmp_path):
    """mlp's act_batch (one call a tick for all routes) against act() route by route."""
    base = ("run", "--agent", "mlp", "--suite", "smoke", "--quiet", "--workers", "1")
    one = _cli(*base, "--out", str(tmp_path / "b1"))
    five = _cli(*base, "--out", str(tmp_path / "b5"), "--batch", "5")
    assert one.returncode == 0 and five.returncode == 0, five.stderr
    same = _cli("check", "--results", str(tmp_path / "b5"), "--same-as", str(tmp_path / "b1"))
    assert same.returncode == 0, same.stdout
    assert "5 routes in both; driven differently: 0" in same.stdout
    lat = load_results(tmp_path / "b5")["_checkpoint"]["records"][0]["eta_bench"]["latency"]
    assert lat["timing"] == "batched" and lat["batch"] == 5 and lat["mean_ms"] is None


@pytest.mark.slow
def test_sigkill_of_a_batched_run_then_resume_drives_only_the_unfinished_routes(tmp_path):
    base = ["run", "--agent", COUNTING_AGENT, "--suite", "smoke", "--routes", ",".join(KILL_ROUTES),
            "--workers", "1", "--batch", "2", "--quiet"]
    ref = _cli(*base, "--out", str(tmp_path / "ref"), env={**os.environ, "ETA_TEST_RESETS": str(tmp_path / "ref.txt")})
    assert ref.returncode == 0, ref.stderr
    reference = _records_by_key(tmp_path / "ref")
    out, killed_log = tmp_path / "killed", tmp_path / "killed.txt"
    # Two slots, an agent each: the first to end its route stops at its next reset, which holds
    # the whole batch: 1 record on disk, 3 resets, 3 routes to go.
    p = subprocess.Popen([sys.executable, "-m", "eta_bench.cli", *base, "--out", str(out)], cwd=ROOT,
                         start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         env={**os.environ, "ETA_TEST_RESETS": str(killed_log), "ETA_TEST_HOLD": "1"})
    try:
        _wait_for(lambda: _n_records(out) == 1 and len(_resets(killed_log)) == 3, "1 record and 3 resets", p)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    finished = {r["route_id"].split("_")[1] for r in load_results(out)["_checkpoint"]["records"]}
    assert len(finished) == 1
    resumed_log = tmp_path / "resumed.txt"
    res = _cli(*base, "--out", str(out), "--resume", env={**os.environ, "ETA_TEST_RESETS": str(resumed_log)})
    assert res.returncode == 0, res.stderr
    assert sorted(_resets(resumed_log)) == sorted(set(KILL_ROUTES) - finished)
    got = _records_by_key(out)
    assert got.keys() == reference.keys()
    for k in got:
        assert _driving(got[k]) == _driving(reference[k])
    assert _fingerprints(out) == _fingerprints(tmp_path / "ref")
