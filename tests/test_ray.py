"""--backend ray against a real local Ray instance started here: same results as local, and
each worker loads its agent once."""
from __future__ import annotations

import pytest

ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'eta-bench[ray]'")

from eta_bench.results import load_results, record_key  # noqa: E402
from eta_bench.runner import RunConfig, run  # noqa: E402


COUNTING_AGENT = """
import os
from pathlib import Path

import numpy as np


class CountingAgent:
    name = "counting"
    sensors = ()

    def __init__(self):
        with open(Path(__file__).with_suffix(".log"), "a") as f:
            f.write(f"{os.getpid()}\\n")

    def reset(self, route):
        pass

    def act(self, obs):
        return np.array([0.3, 0.0])
"""


def test_ray_backend_matches_local(tmp_path):
    agent_file = tmp_path / "counting_agent.py"
    agent_file.write_text(COUNTING_AGENT)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert ray.is_initialized() and ray.cluster_resources().get("CPU") == 2
        # Routes cruise finishes in seconds (on 0001 and 0046 it is pinned or blocked for
        # minutes of simulated time).
        routes = ("0086", "0146", "0196")
        kw = dict(agent="cruise", suite="smoke", routes=routes, workers=2, progress=False)
        r = run(RunConfig(out=str(tmp_path / "ray"), backend="ray", **kw))
        loc = run(RunConfig(out=str(tmp_path / "local"), backend="local", **kw))
        batched = run(RunConfig(out=str(tmp_path / "ray_batch"), backend="ray", batch=2, **kw))
        counted = run(RunConfig(out=str(tmp_path / "counted"), backend="ray",
                                **{**kw, "agent": str(agent_file), "routes": ("0146", "0196"),
                                   "seeds": 2}))
    finally:
        ray.shutdown()
    # 4 runs (2 routes x 2 seeds) on 2 workers: each worker loaded the agent once (the driver
    # loads it once more to check it before the run starts)
    assert counted.done == 4
    pids = agent_file.with_suffix(".log").read_text().split()
    assert len(pids) == len(set(pids)) <= 3, pids
    a = {record_key(x): x for x in load_results(r.results)["_checkpoint"]["records"]}
    b = {record_key(x): x for x in load_results(loc.results)["_checkpoint"]["records"]}
    assert len(a) == 3 and a.keys() == b.keys()
    for k in a:
        assert a[k]["scores"] == b[k]["scores"] and a[k]["status"] == b[k]["status"]
    # --batch 2 on Ray: each actor drives its chunk of routes in lockstep, the same records.
    from eta_bench.results import driving_differences

    assert driving_differences(load_results(batched.results), load_results(loc.results)) == (3, [])
    assert load_results(batched.results)["eta_bench"]["batch"] == 2
