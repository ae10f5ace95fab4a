"""Latency figures of the learned agents on synthetic observations, and their model sizes."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from eta_bench.agents.eta.agent import LearnedAgent, make_agent
from eta_bench.agents.eta.checkpoints import compact_checkpoint
from eta_bench.agents.eta.config import (VARIANTS, CheckpointError, build_model, checkpoint_dir,
                                         load_config)
from eta_bench.agents.models import n_params
from eta_bench.record import DT
from eta_bench.sim.env import Observation


def synthetic_observations(ticks: int, seed: int = 0):
    """A stream of observations at 20 Hz with changing random-ish frames (no simulator)."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (128, 256, 3), dtype=np.uint8)
    for t in range(ticks):
        img = np.roll(base, 2 * t, axis=1)
        yield Observation(tick=t, time=t * DT, speed=5.0 + 0.01 * t, pose=np.zeros(3),
                          target_points=np.array([[10.0, 0.5], [30.0, 1.0]]), command=4,
                          progress=0.0, route=None, images={"camera": img})


def bench_agents(ticks: int = 100, agents: list[str] | None = None, hz: float | None = 20.0,
                 config_dir: str | Path | None = None, rounds: int = 5) -> list[dict]:
    """Times every variant in this process on the same synthetic observation stream.

    The agents take turns: `rounds` rounds, each agent running its next ticks / rounds ticks per
    round, the order rotated every round, so that a drift of the machine's speed (other processes,
    clock changes) falls on every agent alike. hz: pace each agent's ticks in real time (a 20 Hz
    camera; None: back to back). Trained weights are used where agents/<name>.pt exists, untrained
    ones otherwise (latency does not depend on them; the "weights" field says which).
    """
    names = agents or list(VARIANTS)
    rounds = max(1, min(rounds, ticks))
    made: list[tuple[LearnedAgent, object]] = []
    try:
        for name in names:
            cfg = load_config(name, config_dir)
            path = checkpoint_dir() / f"{cfg.checkpoint_name}.pt"
            agent = make_agent(name, cfg, checkpoint=path if path.is_file() else False)
            agent.reset(None)
            made.append((agent, synthetic_observations(ticks)))
        for r in range(rounds):
            n = ticks // rounds + (1 if r < ticks % rounds else 0)
            for agent, stream in made[r % len(made):] + made[:r % len(made)]:
                _pace(agent, stream, n, hz)
        return [_bench_row(agent) for agent, _ in made]
    finally:
        for agent, _ in made:
            agent.close()


def _pace(agent: LearnedAgent, stream, n: int, hz: float | None) -> None:
    t_next = time.perf_counter()
    for _ in range(n):
        agent.act(next(stream))
        if hz:
            t_next += 1.0 / hz
            time.sleep(max(0.0, t_next - time.perf_counter()))


def _bench_row(agent: LearnedAgent) -> dict:
    info = agent.info()
    return {"agent": agent.name, "latency_ms_median": info["latency_ms_median"],
            "latency_ms_p95": info["latency_ms_p95"], "cpu_ms_median": info["cpu_ms_median"],
            "large_encoder_frames_per_s": info["large_encoder_frames_per_s"],
            "mode": info["mode"], "weights": "trained" if info["weights"] != "untrained" else "untrained",
            "params": n_params(agent.model), "stale_ticks": info.get("stale_ticks", 0),
            "jit": info.get("jit", False)}


def model_sizes(config_dir: str | Path | None = None) -> dict[str, dict]:
    """Parameter counts per part of each variant."""
    out = {}
    for name in VARIANTS:
        m = build_model(load_config(name, config_dir))
        parts = {"total": n_params(m)}
        for part in ("large", "small", "forecaster", "action", "mask_head"):
            if hasattr(m, part):
                parts[part] = n_params(getattr(m, part))
        out[name] = parts
    return out


def _main(argv: list[str]) -> int:
    """python -m eta_bench.agents.eta: the latency bench;
    python -m eta_bench.agents.eta compact agents/*.pt: rewrite checkpoints in the compact format."""
    if argv[:1] == ["compact"]:
        if len(argv) < 2:
            print("usage: python -m eta_bench.agents.eta compact CHECKPOINT.pt ...")
            return 2
        rc = 0
        for p in argv[1:]:
            try:
                r = compact_checkpoint(p)
                print(f"{p}: {r['status']}, {r['bytes_before'] / 1e6:.1f} MB -> {r['bytes_after'] / 1e6:.1f} MB")
            except CheckpointError as exc:
                print(f"{p}: error: {exc}")
                rc = 1
        return rc
    print(json.dumps(bench_agents(), indent=1))
    return 0
