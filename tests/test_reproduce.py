"""eta-bench reproduce's stages: each runs once, and its wall time counts every attempt."""
from __future__ import annotations

import json
import time

import pytest

from eta_bench import reproduce


def _slow(seconds, fail=False):
    calls = []

    def fn():
        calls.append(1)
        time.sleep(seconds)
        if fail:
            raise RuntimeError("stopped half way")

    return fn, calls


def test_a_stage_counts_its_failed_attempt_and_runs_once(tmp_path):
    first, _ = _slow(0.3, fail=True)
    with pytest.raises(RuntimeError):
        reproduce._stage(tmp_path, "train-x", first)
    partial = tmp_path / "stages" / "train-x.partial"
    assert json.loads(partial.read_text())["wall_s"] >= 0.3
    assert not (tmp_path / "stages" / "train-x.done").exists()

    second, _ = _slow(0.2)
    reproduce._stage(tmp_path, "train-x", second)
    done = json.loads((tmp_path / "stages" / "train-x.done").read_text())
    assert 0.5 <= done["wall_s"] < 5.0  # both attempts
    assert not partial.exists()

    third, calls = _slow(0.0)
    reproduce._stage(tmp_path, "train-x", third)
    assert calls == []  # done before: skipped


def test_a_running_stage_writes_its_time_so_far(tmp_path, monkeypatch):
    monkeypatch.setattr(reproduce, "HEARTBEAT_S", 0.05)
    seen = []

    def fn():  # a stage that would be killed: what is on disk while it runs
        time.sleep(0.3)
        seen.append(json.loads((tmp_path / "stages" / "collect.partial").read_text())["wall_s"])

    reproduce._stage(tmp_path, "collect", fn)
    assert seen and 0.1 <= seen[0] <= 0.3 + 1.0


def test_dart_recoveries_come_from_every_nth_demonstration_route():
    demo = reproduce.train_routes("train", 2)
    assert len(demo) == 88  # 2 of each of the 44 types
    assert reproduce.dart_routes("train", 2, 2) == demo[::2]
    assert reproduce.dart_routes("train", 2, 0) == []
    assert len(reproduce.dart_routes("train", 0, 2)) == 550  # all 1,100 train routes, every 2nd
