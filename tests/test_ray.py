"""--backend ray against a real local Ray instance started here: same results as local."""
from __future__ import annotations

import pytest

ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'eta-bench[ray]'")

from eta_bench.results import load_results, record_key  # noqa: E402
from eta_bench.runner import RunConfig, run  # noqa: E402


def test_ray_backend_matches_local(tmp_path):
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert ray.is_initialized() and ray.cluster_resources().get("CPU") == 2
        routes = ("0001", "0046", "0086")
        kw = dict(agent="cruise", suite="smoke", routes=routes, workers=2, progress=False)
        r = run(RunConfig(out=str(tmp_path / "ray"), backend="ray", **kw))
        loc = run(RunConfig(out=str(tmp_path / "local"), backend="local", **kw))
    finally:
        ray.shutdown()
    a = {record_key(x): x for x in load_results(r.results)["_checkpoint"]["records"]}
    b = {record_key(x): x for x in load_results(loc.results)["_checkpoint"]["records"]}
    assert len(a) == 3 and a.keys() == b.keys()
    for k in a:
        assert a[k]["scores"] == b[k]["scores"] and a[k]["status"] == b[k]["status"]
