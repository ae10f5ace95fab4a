"""A fresh checkout runs the committed learned agents: `eta-bench run --agent async --suite smoke`."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from eta_bench.agents.eta import checkpoint_dir

ROOT = Path(__file__).resolve().parents[1]


def test_async_runs_with_the_committed_checkpoint(tmp_path):
    res = subprocess.run([sys.executable, "-m", "eta_bench.cli", "run", "--agent", "async", "--suite",
                          "smoke", "--routes", "0046", "--batch", "1", "--out", str(tmp_path / "a"),
                          "--quiet"],  # unbatched: its records carry the agent's latency
                         cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    rec = json.loads((tmp_path / "a" / "seed_0" / "results.json").read_text())["_checkpoint"]["records"][0]
    assert rec["eta_bench"]["agent"] == "async"
    assert rec["status"] != "Failed - Agent couldn't be set up", rec["eta_bench"]["detail"]
    assert rec["status"] != "Failed - Agent crashed", rec["eta_bench"]["detail"]
    lat = rec["eta_bench"]["latency"]
    assert lat["engine"] != "sync" and 0 < lat["latency_ms_median"] <= lat["latency_ms_p95"]
    # The committed weights drove it, not untrained ones.
    assert Path(lat["weights"]).resolve() == (checkpoint_dir() / "async.pt").resolve(), lat["weights"]
    # It drives along its route inside the route's lanes (an untrained model's random steering
    # leaves the lanes within seconds).
    assert rec["scores"]["score_route"] >= 30.0, rec["status"]
    assert rec["eta_bench"]["outside_route_pct"] < 10.0
    assert rec["status"] != "Failed - Agent deviated from the route"
