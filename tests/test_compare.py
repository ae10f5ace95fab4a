"""`eta-bench compare`: a paired bootstrap over routes of the DS and SR difference of two runs."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from eta_bench.compare import bootstrap_difference, compare, paired
from eta_bench.leaderboard import _records_of

ROOT = Path(__file__).resolve().parents[1]
CRUISE = ROOT / "results" / "world_v2" / "cruise_bench2drive220"
MLP = ROOT / "results" / "world_v2" / "mlp_bench2drive220"


def test_interval_known_answers():
    same = np.column_stack([np.arange(50.0), np.arange(50.0)])
    r = bootstrap_difference(same)
    assert r["diff"] == r["low"] == r["high"] == 0.0 and not r["beyond_noise"]
    shifted = np.column_stack([np.arange(50.0) + 3.0, np.arange(50.0)])  # every pair 3 apart
    r = bootstrap_difference(shifted)
    assert r["diff"] == r["low"] == r["high"] == 3.0 and r["beyond_noise"]
    rng = np.random.default_rng(1)
    noisy = np.column_stack([rng.normal(0.0, 10.0, 400), np.zeros(400)])
    r = bootstrap_difference(noisy, seed=2)
    # about the mean +- 1.96 standard errors (10 / sqrt(400) = 0.5)
    assert abs((r["high"] - r["low"]) - 2 * 1.96 * noisy[:, 0].std() / 20.0) < 0.15
    assert r["low"] < r["diff"] < r["high"]


def test_pairs_routes_by_id_and_matches_the_leaderboards_ds():
    a, b = _records_of(CRUISE), _records_of(MLP)
    ds, sr = paired(a, b[::-1])  # order does not matter, the route ids pair them
    assert ds.shape == (220, 2)
    np.testing.assert_allclose(ds[:, 0].mean(), 56.66, atol=0.005)  # cruise's committed DS
    res = compare(a, b[:100])
    assert res["ds"]["routes"] == 100  # only routes both hold
    out = subprocess.run([sys.executable, "-m", "eta_bench.cli", "compare", str(CRUISE), str(MLP), "--json"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["ds"]["beyond_noise"] and got["ds"]["low"] > 40


def test_bad_input_is_one_line():
    out = subprocess.run([sys.executable, "-m", "eta_bench.cli", "compare", str(CRUISE), str(ROOT / "nope")],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and "nope" in out.stderr and len(out.stderr.strip().splitlines()) == 1
