"""The ETA agents: every variant acts, f_large stays off the async critical path and batches
waiting frames, checkpoints that do not match their config fail in one clear line."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch

from eta_bench.agents import eta
from eta_bench.agents.base import _REGISTRY
from eta_bench.agents.eta import CheckpointError, WaypointController, make_agent, tiny
from eta_bench.agents.large_worker import LargeEncoderProcess
from eta_bench.agents.models import ViT, n_params, pool2x2


def _agent(name, worker=None, **kw):
    """A tiny untrained variant; worker: where f_large runs ("thread" lets a test slow it down)."""
    cfg = tiny(eta.load_config(name))
    if worker:
        cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, large_worker=worker))
    return make_agent(name, cfg, checkpoint=False, **kw)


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


def test_async_critical_path_never_calls_the_large_encoder_thread_worker():
    agent = _agent("async", "thread")
    agent.reset(None)
    try:
        for obs in eta.synthetic_observations(30):
            agent.act(obs)
            # Pace the stream by the worker (a loaded machine may encode slower than 20 Hz),
            # so that the frame of t - 0.5 s is cached when tick t comes.
            key, deadline = int(round(obs.time * 1000)), time.monotonic() + 10.0
            while time.monotonic() < deadline:
                with agent.engine._cv:
                    cache = agent.engine._caches[0]
                    if cache and max(cache) >= key:
                        break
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


def test_waiting_frames_are_encoded_in_batches_thread_worker():
    agent = _agent("async", "thread")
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


def test_async_uses_exactly_the_frame_of_half_a_second_ago_and_waits_off_the_clock():
    # f_large (60 ms) is slower than the simulator feeds frames (back to back): the agent waits for
    # the frame of t - 0.5 s instead of taking an older one, and the wait is not latency.
    agent = _agent("async", "thread")
    agent.large.module = _Slow(agent.large.module, 0.06)
    agent.reset(None)
    try:
        used = []
        for obs in eta.synthetic_observations(30):
            agent.act(obs)
            used.append((int(round(obs.time * 1000)), agent.last_feature_key))
        assert all(k == max(t - 500, 0) for t, k in used)
        info = agent.info()
        assert info["stale_ticks"] == 0 and info["waited_ticks"] >= 2  # a wait may cover a batch
        assert info["waited_ms_total"] > 100.0
        assert info["latency_ms_median"] < 30.0  # the 60 ms encodes are not on the clock
    finally:
        agent.close()


def test_without_waiting_a_slow_worker_gives_stale_features():
    cfg = tiny(eta.load_config("async"))
    cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, wait_for_past=False,
                                                               large_worker="thread"))
    agent = make_agent("async", cfg, checkpoint=False)
    agent.large.module = _Slow(agent.large.module, 0.06)
    agent.reset(None)
    try:
        for obs in eta.synthetic_observations(30):
            agent.act(obs)
        assert agent.info()["stale_ticks"] > 0 and agent.info()["waited_ticks"] == 0
    finally:
        agent.close()


def test_process_worker_feeds_the_critical_path_without_it_calling_the_large_encoder():
    agent = _agent("async", "process")
    agent.reset(None)
    try:
        assert isinstance(agent.engine, LargeEncoderProcess) and agent.engine.pid != os.getpid()
        frames = {}
        for obs in eta.synthetic_observations(30):
            agent.act(obs)
            frames[int(round(obs.time * 1000))] = obs.images["camera"]
        assert len(agent.large.calls) == 0  # nothing in this process ran f_large
        key = agent.last_feature_key
        assert key == 29 * 50 - 500  # the frame of t - 0.5 s, encoded by the child
        img = torch.from_numpy(frames[key]).permute(2, 0, 1)[None]
        with torch.inference_mode():
            want = agent.model.pool(agent.model.large(img))
        got = agent.engine.lookup(key)[1]
        assert torch.equal(got, want)  # the same weights and ops: bit-identical features
        assert agent.info()["large_encoder_frames_per_s"] > 0 and agent.info()["large_worker"] == "process"
    finally:
        agent.close()


def test_process_and_thread_workers_drive_identically():
    ctrls = {}
    for worker in ("thread", "process"):
        torch.manual_seed(0)  # the same untrained weights (the child copies them when it starts)
        agent = _agent("async", worker)
        agent.reset(None)
        try:
            ctrls[worker] = np.array([agent.act(obs) for obs in eta.synthetic_observations(25)])
        finally:
            agent.close()
    assert np.array_equal(ctrls["thread"], ctrls["process"])


@pytest.mark.parametrize("name", [n for n in eta.VARIANTS if n != "mlp"])
def test_traced_inference_drives_bit_identically_to_eager(name):
    ctrls = {}
    for jit in (False, True):
        torch.manual_seed(0)  # the same untrained weights both times
        cfg = tiny(eta.load_config(name))
        cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, jit=jit))
        agent = make_agent(name, cfg, checkpoint=False)
        agent.reset(None)
        try:
            # jit: every part really is a trace (no silent fall-back); off: none is
            assert all(isinstance(p, torch.jit.ScriptModule) == jit for p in agent._parts)
            assert agent.info()["jit"] == jit
            ctrls[jit] = np.array([agent.act(obs) for obs in eta.synthetic_observations(25)])
        finally:
            agent.close()
    assert np.array_equal(ctrls[False], ctrls[True])


def _vit_engine(max_batch=8):
    cfg = eta.load_config("async").model.encoder  # full size: an encode takes milliseconds
    vit = ViT(cfg).eval()
    return vit, LargeEncoderProcess(vit, cfg.grid, (3, cfg.height, cfg.width), max_batch=max_batch)


def test_process_worker_encodes_waiting_frames_in_batches_and_cleans_up():
    vit, engine = _vit_engine()
    try:
        frames = [torch.randint(0, 255, (3, 128, 256), dtype=torch.uint8) for _ in range(24)]
        for i, f in enumerate(frames):  # a burst: far faster than f_large encodes
            engine.submit(50 * i, f)
        engine.wait_key(50 * 23)
        assert sum(engine.batch_sizes) == 24 and max(engine.batch_sizes) > 1
        assert max(engine.batch_sizes) <= 8 and engine.dropped == 0
        with torch.inference_mode():
            want = pool2x2(vit(torch.stack(frames[5:6])), vit.cfg.grid)
        assert torch.allclose(engine.lookup(250)[1], want, atol=1e-5)  # batched: same to fp32 rounding
        with pytest.raises(ValueError, match="uint8 frames of shape"):
            engine.submit(5000, torch.zeros(3, 64, 64, dtype=torch.uint8))
    finally:
        engine.close()
    assert engine._proc.poll() is not None  # the child is gone
    assert not os.path.exists(engine.ring_path)  # unlinked once the child had mapped it


def test_an_unknown_large_worker_is_one_clear_config_error(tmp_path):
    text = (eta.AGENTS_DIR / "async.toml").read_text().replace('large_worker = "process"', 'large_worker = "gpu"')
    (tmp_path / "async.toml").write_text(text)
    with pytest.raises(eta.ConfigError, match="large_worker must be 'process' or 'thread', got 'gpu'"):
        eta.load_config("async", tmp_path)


def test_a_dead_process_worker_is_one_clear_error():
    _, engine = _vit_engine()
    try:
        engine._proc.kill()
        engine._proc.wait()
        frame = torch.zeros(3, 128, 256, dtype=torch.uint8)
        with pytest.raises(RuntimeError, match="f_large worker process"):
            for i in range(200):  # the first writes may still land in the pipe's buffer
                engine.submit(50 * i, frame)
            engine.wait_key(0, timeout=5.0)
    finally:
        engine.close()


def test_process_worker_exits_with_its_parent(tmp_path):
    code = ("import os, sys; from eta_bench.agents import eta; from eta_bench.agents.models import ViT; "
            "from eta_bench.agents.large_worker import LargeEncoderProcess; "
            "c = eta.tiny(eta.load_config('async')).model.encoder; "
            "e = LargeEncoderProcess(ViT(c), c.grid, (3, c.height, c.width)); "
            "print(e.pid, flush=True); os._exit(0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and _alive(pid):
        time.sleep(0.05)
    assert not _alive(pid)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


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


def test_checkpoints_load_from_the_folder_the_environment_names(tmp_path, monkeypatch):
    import shutil

    from eta_bench.agents.eta import AGENTS_DIR, CHECKPOINTS_ENV

    monkeypatch.setenv(CHECKPOINTS_ENV, str(tmp_path))
    with pytest.raises(CheckpointError, match=str(tmp_path / "mlp.pt")):
        make_agent("mlp")
    shutil.copy(AGENTS_DIR / "mlp.pt", tmp_path / "mlp.pt")
    assert make_agent("mlp").weights == str(tmp_path / "mlp.pt")
    monkeypatch.delenv(CHECKPOINTS_ENV)
    assert make_agent("mlp").weights == str(AGENTS_DIR / "mlp.pt")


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
        assert 0 < r["latency_ms_median"] <= r["latency_ms_p95"] and r["weights"] in ("trained", "untrained")
        assert r["params"] == n_params(eta.build_model(eta.load_config(r["agent"])))
        assert r["mode"] == ("async" if r["agent"] == "async" else "sync")
    assert rows[0]["large_encoder_frames_per_s"] > 0 and rows[2]["large_encoder_frames_per_s"] is None


# --- compact checkpoints: f_large by reference to the shared pre-trained encoder ---------------------

def _trained_like(name, tmp_path, seed=0):
    """A tiny variant initialised from a pre-trained encoder file in tmp_path (as train() does),
    with everything but f_large moved off its initial values (as training does)."""
    cfg = tiny(eta.load_config(name))
    torch.manual_seed(seed)
    enc = eta.save_encoder(tmp_path / eta.PRETRAINED, eta.build_model(cfg).large, cfg.model.encoder)
    model = eta.build_model(cfg)
    model.init_encoders(eta.load_encoder_state(enc, cfg.model.encoder))
    with torch.no_grad():
        for k, p in model.named_parameters():
            if not k.startswith("large."):
                p.add_(0.01 * torch.randn_like(p))
    return cfg, model, enc


def _controls(name, cfg, path, ticks=8):
    agent = make_agent(name, cfg, checkpoint=path)
    agent.reset(None)
    try:
        return np.stack([agent.act(obs) for obs in eta.synthetic_observations(ticks)]), agent.model.state_dict()
    finally:
        agent.close()


@pytest.mark.parametrize("name", ["base", "async"])
def test_compact_checkpoint_round_trip_is_bit_identical(name, tmp_path):
    cfg, model, enc = _trained_like(name, tmp_path)
    old = eta.save_checkpoint(tmp_path / f"{name}.pt", model, cfg, {"steps": 3}, encoder=None)
    ck_old = torch.load(old, weights_only=True)
    assert ck_old["format"] == 1 and "encoder_ref" not in ck_old  # the format the running job writes
    old_sd = eta.checkpoint_state(old)
    u_old, m_old = _controls(name, cfg, old)  # old format still loads
    r = eta.compact_checkpoint(old)
    assert r["status"] == "compacted" and r["bytes_after"] < r["bytes_before"] and r["dropped"] > 0
    assert not list(tmp_path.glob(".*tmp"))  # no temp file left
    ck = torch.load(old, weights_only=True)
    ref = ck["encoder_ref"]
    assert ck["format"] == eta.CHECKPOINT_FORMAT and ref["file"] == eta.PRETRAINED
    assert ref["sha256"] == eta.encoder_digest(torch.load(enc, weights_only=True)["state_dict"])
    assert not any(k.startswith("large.") for k in ck["state_dict"])  # f_large by reference only
    if cfg.model.uses_small:  # the trained small encoder is stored
        assert any(k.startswith("small.") for k in ck["state_dict"])
    assert ck["extra"] == {"steps": 3} and ck["architecture"] == ck_old["architecture"]
    new_sd = eta.checkpoint_state(old)
    assert set(new_sd) == set(old_sd)
    assert all(new_sd[k].dtype == v.dtype and torch.equal(new_sd[k], v) for k, v in old_sd.items())
    u_new, m_new = _controls(name, cfg, old)
    assert all(torch.equal(m_new[k], v) for k, v in m_old.items())
    np.testing.assert_array_equal(u_new, u_old)
    assert eta.compact_checkpoint(old)["status"] == "already compact"


def test_save_checkpoint_writes_compact_beside_the_pretrained_encoder(tmp_path):
    cfg, model, _ = _trained_like("async", tmp_path)
    compact = eta.save_checkpoint(tmp_path / "async.pt", model, cfg)  # "auto": encoder beside it
    full = eta.save_checkpoint(tmp_path / "full" / "async.pt", model, cfg)  # no encoder there
    assert "encoder_ref" in torch.load(compact, weights_only=True)
    assert "encoder_ref" not in torch.load(full, weights_only=True)
    assert compact.stat().st_size < 0.8 * full.stat().st_size
    a, b = eta.checkpoint_state(compact), eta.checkpoint_state(full)
    assert set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)
    # an f_large that changed (fine-tuned) is stored, not referenced
    with torch.no_grad():
        next(model.large.parameters()).add_(1.0)
    ck = torch.load(eta.save_checkpoint(tmp_path / "ft.pt", model, cfg), weights_only=True)
    first = next(k for k, _ in model.named_parameters() if k.startswith("large."))
    assert first in ck["state_dict"] and first not in ck["encoder_ref"]["keys"]


def test_compact_checkpoint_with_a_missing_or_different_encoder_is_one_clear_line(tmp_path):
    cfg, model, enc = _trained_like("base", tmp_path)
    path = eta.save_checkpoint(tmp_path / "base.pt", model, cfg)
    assert "encoder_ref" in torch.load(path, weights_only=True)
    torch.manual_seed(123)
    eta.save_encoder(enc, eta.build_model(cfg).large, cfg.model.encoder)  # retrained / replaced
    with pytest.raises(CheckpointError) as e:
        make_agent("base", cfg, checkpoint=path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and str(enc) in msg and "sha256" in msg
    enc.unlink()
    with pytest.raises(CheckpointError) as e:
        make_agent("base", cfg, checkpoint=path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and str(enc) in msg and "missing" in msg


def test_compact_cli_and_what_it_leaves_alone(tmp_path, capsys):
    cfg, model, enc = _trained_like("base", tmp_path)
    old = eta.save_checkpoint(tmp_path / "base.pt", model, cfg, encoder=None)
    mcfg = tiny(eta.load_config("mlp"))
    mlp = eta.save_checkpoint(tmp_path / "mlp.pt", eta.build_model(mcfg), mcfg)
    mlp_bytes = mlp.read_bytes()
    assert eta._main(["compact", str(old), str(mlp), str(enc)]) == 0
    out = capsys.readouterr().out
    assert "compacted" in out and "nothing shared" in out and "not a variant" in out
    assert mlp.read_bytes() == mlp_bytes and "encoder_ref" in torch.load(old, weights_only=True)
    lone = tmp_path / "lone"
    lone.mkdir()
    old2 = eta.save_checkpoint(lone / "base.pt", model, cfg)  # no encoder beside it
    before = old2.read_bytes()
    with pytest.raises(CheckpointError, match="no pre-trained encoder"):
        eta.compact_checkpoint(old2)
    assert old2.read_bytes() == before


def test_the_forecaster_reads_the_agents_own_prediction_of_half_a_second_ago():
    # f_forecast at tick t must be fed what this agent's action model gave at t - 0.5 s (10 ticks):
    # its residuals, speed and target points; the first tick only gets the prior, and before 0.5 s
    # the route's first frame stands in. Speed and target points change every tick, so any other
    # tick's conditioning (or the prior) differs.
    from eta_bench.agents.models import prior_residuals

    agent = _agent("async", "thread")
    fed, made = [], []

    class Recording(torch.nn.Module):
        def __init__(self, inner, record):
            super().__init__()
            self.inner, self.record = inner, record

        def forward(self, *args):
            out = self.inner(*args)
            self.record(args, out)
            return out

    agent._forecast = Recording(agent._forecast, lambda a, out: fed.append(tuple(x.clone() for x in a[1:])))
    agent._action = Recording(agent._action, lambda a, out: made.append((out[0].clone(), a[1].clone(), a[2].clone())))
    agent.reset(None)
    try:
        for obs in eta.synthetic_observations(30):
            tp = obs.target_points + np.array([[0.2 * obs.tick, -0.03 * obs.tick], [0.0, 0.0]])
            agent.act(dataclasses.replace(obs, target_points=tp))
    finally:
        agent.close()
    n = round(agent.cfg.runtime.delta / 0.05)
    assert n == 10 and len(fed) == len(made) == 30
    res0, speed0, tp0 = made[0]
    assert torch.equal(fed[0][0], prior_residuals(speed0)) and torch.equal(fed[0][1], speed0)
    for t in range(1, 30):
        src = made[max(t - n, 0)]
        for got, want in zip(fed[t], src):
            assert torch.equal(got, want), t
    # The predictions it was fed are not the prior (so the check above can tell them apart).
    assert not torch.allclose(fed[20][0], prior_residuals(fed[20][1]), atol=1e-3)
    assert not torch.equal(fed[20][2], fed[21][2])


_SLOT_FIGURES = ("stale_ticks",)  # waited_ticks: whether the worker was done yet, timing


# Async variants on the thread worker (a process worker per agent costs seconds to start); the
# process worker on async itself.
@pytest.mark.parametrize("name,worker", [(n, "thread" if eta.load_config(n).is_async else None)
                                         for n in eta.VARIANTS] + [("async", "process")])
def test_act_batch_gives_each_slot_the_controls_of_act_bit_for_bit(name, worker):
    """Three slots on three frame streams, slot 1 starting a new route halfway: act_batch's
    controls, paths and latency-free figures equal those of one agent per route calling act().
    Async variants: one f_large worker serves the three slots' streams (each slot reads the
    features of its own frame of t - 0.5 s)."""
    def same_weights():  # the process worker copies f_large's weights when it starts
        torch.manual_seed(7)
        return _agent(name, worker)

    batched = same_weights()
    streams = [list(eta.synthetic_observations(24, seed=s)) for s in range(4)]
    singles = []
    try:
        for k in range(3):
            s = same_weights()
            assert all(torch.equal(v, batched.model.state_dict()[n]) for n, v in s.model.state_dict().items())
            s.reset(None)
            singles.append(s)
            batched.reset_slot(k, None)
        for t in range(24):
            if t == 12:  # slot 1's route ends; the next one starts on another stream
                batched.reset_slot(1, None)
                singles[1].reset(None)
                streams[1] = streams[3][:12] * 2
            obs = [streams[k][t] for k in range(3)]
            got = batched.act_batch(obs, [0, 1, 2])
            for k in range(3):
                want = singles[k].act(obs[k])
                assert np.array_equal(got[k], want), (name, t, k)
                assert np.array_equal(batched.predicted_paths[k], singles[k].predicted_path)
                if batched.cfg.is_async:
                    assert batched._slot_states[k]["last_feature_key"] == singles[k].last_feature_key
        for k in range(3):
            mine, alone = batched.info_slot(k), singles[k].info()
            assert {f: mine.get(f) for f in _SLOT_FIGURES} == {f: alone.get(f) for f in _SLOT_FIGURES}
        if batched.cfg.is_async:
            assert max(batched.engine.batch_sizes) > 1  # the slots' frames went in together
    finally:
        for a in [batched, *singles]:
            a.close()


def test_every_variant_is_batched_through_act_batch():
    from eta_bench.runner import has_act_batch

    for name in ("async", "base", "mlp"):
        agent = _agent(name)
        try:
            assert has_act_batch(agent), name
        finally:
            agent.close()


def test_a_slot_whose_controller_fails_is_that_slots_result_only(monkeypatch):
    agent = _agent("mlp")
    for k in range(2):
        agent.reset_slot(k, None)
    obs = list(eta.synthetic_observations(2))
    real = eta.WaypointController.__call__
    bad = agent._slot_states[1]["controller"]

    def fails_for_slot_1(self, *a):
        if self is bad:
            raise RuntimeError("controller of slot 1")
        return real(self, *a)

    monkeypatch.setattr(eta.WaypointController, "__call__", fails_for_slot_1)
    got = agent.act_batch(obs, [0, 1])
    assert isinstance(got[1], RuntimeError) and got[0].shape == (2,)


def test_open_loop_probe_scores_a_checkpoint_on_collected_frames(tmp_path):
    from eta_bench.agents.eta.probe import open_loop
    from eta_bench.data.collect import collect

    folder = tmp_path / "d"
    collect("smoke", str(folder), agent="expert", routes=["0046"], progress=False)
    good = open_loop("agents/base.pt", str(folder), every=4)
    assert good["frames"] > 20 and good["stop_frames"] > 0
    assert 0 <= good["stop_predicted_share"] <= 1
    # untrained weights are far off the expert's waypoints; the trained ones much closer
    untrained = tmp_path / "untrained.pt"
    from eta_bench.agents.eta import load_config
    from eta_bench.agents.eta.config import build_model
    from eta_bench.agents.eta.checkpoints import save_checkpoint

    cfg = load_config("base")
    save_checkpoint(untrained, build_model(cfg), cfg, {}, encoder=None)
    bad = open_loop(str(untrained), str(folder), every=4)
    assert good["waypoints_l1"] < 0.5 * bad["waypoints_l1"]
    with pytest.raises(ValueError, match="features"):
        open_loop("agents/async.pt", str(folder), variant="async")
