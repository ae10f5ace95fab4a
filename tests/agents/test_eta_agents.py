"""The ETA agents: every variant acts, f_large stays off the async critical path and batches
waiting frames, checkpoints that do not match their config fail in one clear line."""
from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
import torch

from eta_bench.agents import eta
from eta_bench.agents.base import _REGISTRY
from eta_bench.agents.eta import CheckpointError, WaypointController, make_agent, tiny


def _agent(name, **kw):
    return make_agent(name, tiny(eta.load_config(name)), checkpoint=False, **kw)


def _main_thread_calls(agent) -> int:
    main = threading.get_ident()
    return sum(1 for tid, _, _ in agent.large.calls if tid == main)


@pytest.mark.parametrize("name", list(eta.VARIANTS))
def test_every_variant_is_registered_builds_and_acts(name):
    assert name in _REGISTRY
    agent = _agent(name)
    agent.reset(None)
    try:
        for obs in eta.synthetic_observations(14):
            u = agent.act(obs)
            assert u.shape == (2,) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
        assert agent.predicted_path.shape == (10, 2)
        assert agent.last_latency_ms() > 0
        info = agent.info()
        for k in ("latency_ms_median", "latency_ms_p95", "large_encoder_frames_per_s", "mode"):
            assert k in info
        assert info["latency_ms_median"] > 0
        assert info["mode"] == ("async" if agent.cfg.is_async else "sync")
    finally:
        agent.close()


def test_async_critical_path_never_calls_the_large_encoder():
    agent = _agent("async")
    agent.reset(None)
    try:
        for obs in eta.synthetic_observations(30):
            agent.act(obs)
            time.sleep(0.002)
        assert len(agent.large.calls) > 0  # the worker did encode
        assert _main_thread_calls(agent) == 0
        assert agent.last_feature_key == 29 * 50 - 500  # the frame of t - 0.5 s
    finally:
        agent.close()


def test_thread_check_catches_a_critical_path_that_calls_the_large_encoder():
    # F runs f_large on the current frame inside act(): the same check must see it.
    for name in ("gt-forecast-test", "base"):
        agent = _agent(name)
        agent.reset(None)
        for obs in eta.synthetic_observations(3):
            agent.act(obs)
        assert _main_thread_calls(agent) == 3
        agent.close()


class _Slow(torch.nn.Module):
    def __init__(self, inner, delay):
        super().__init__()
        self.inner, self.delay = inner, delay

    def forward(self, x):
        time.sleep(self.delay)
        return self.inner(x)


def test_waiting_frames_are_encoded_in_batches():
    agent = _agent("async")
    agent.large.module = _Slow(agent.large.module, 0.05)  # f_large slower than the ticks come
    agent.reset(None)
    try:
        for obs in eta.synthetic_observations(60):
            agent.act(obs)
            time.sleep(0.005)  # frames come every ~6 ms, f_large takes 50 ms
        assert max(agent.engine.batch_sizes) > 1
        assert max(b for _, b, _ in agent.large.calls) > 1
        assert _main_thread_calls(agent) == 0
        assert agent.info()["large_batch_max"] > 1
    finally:
        agent.close()


def test_reset_starts_a_fresh_route():
    agent = _agent("async")
    try:
        for _ in range(2):
            agent.reset(None)
            for obs in eta.synthetic_observations(5):
                agent.act(obs)
            assert agent.last_feature_key == 0  # first 0.5 s: the earliest frame of this route
    finally:
        agent.close()


def test_checkpoint_config_mismatch_is_one_clear_line(tmp_path):
    cfg = tiny(eta.load_config("base"))
    path = eta.save_checkpoint(tmp_path / "base.pt", eta.build_model(cfg), cfg)
    assert path.stat().st_size < 1_000_000
    agent = make_agent("base", cfg, checkpoint=path)  # matching: loads
    assert agent.weights == str(path)
    deeper = dataclasses.replace(cfg, model=dataclasses.replace(
        cfg.model, encoder=dataclasses.replace(cfg.model.encoder, depth=9)))
    with pytest.raises(CheckpointError) as e:
        make_agent("base", deeper, checkpoint=path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and "model.encoder.depth" in msg and "6" in msg and "9" in msg
    other = tiny(eta.load_config("async"))
    with pytest.raises(CheckpointError, match="model.features"):
        make_agent("async", other, checkpoint=path)
    with pytest.raises(CheckpointError, match="not found"):
        make_agent("base", cfg, checkpoint=tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="unreadable"):
        make_agent("base", cfg, checkpoint=tmp_path / "junk.pt")


def test_gt_forecast_test_uses_the_async_checkpoint():
    f, a = eta.load_config("gt-forecast-test"), eta.load_config("async")
    assert f.checkpoint_name == "async" and f.architecture() == a.architecture()
    assert not f.is_async and a.is_async


def test_controller_known_answers():
    c = WaypointController(eta.load_config("base").controller)
    straight = np.stack([np.arange(1, 11) * 1.0, np.zeros(10)], 1)  # 1 m per 0.5 s: 2 m/s
    path = np.stack([2.5 + np.arange(20.0), np.zeros(20)], 1)
    assert c.target_speed(straight) == pytest.approx(2.0)
    acc, steer = c(straight, path, speed=0.0)
    assert acc > 0 and steer == pytest.approx(0.0)
    c.reset()
    acc, _ = c(straight * 0.01, path, speed=3.0)  # target speed tiny: brake
    assert acc == -1.0
    right = path + np.array([0.0, 1.0]) * (np.arange(20)[:, None] * 0.3)
    _, steer = c(straight, right, speed=3.0)
    assert steer > 0  # y right -> steer right


def test_bench_agents_times_agents_side_by_side():
    rows = eta.bench_agents(ticks=12, agents=["base", "async", "mlp"], hz=None)
    assert [r["agent"] for r in rows] == ["base", "async", "mlp"]
    for r in rows:
        assert r["latency_ms_median"] > 0 and r["weights"] in ("trained", "untrained")
    assert rows[0]["large_encoder_frames_per_s"] > 0 and rows[2]["large_encoder_frames_per_s"] is None
