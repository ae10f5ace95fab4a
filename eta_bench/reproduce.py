"""From nothing to the leaderboard: collection, training of every variant, evaluation, tables."""
from __future__ import annotations

import dataclasses
import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

VARIANTS = ("mlp", "base", "async", "async-no-forecast-loss", "async-no-small", "async-no-mask",
            "small-only", "gt-forecast", "gt-forecast-test", "base-no-mask")
SEEDED = ("base", "async")  # evaluated over several seeds
LATENCY_RUNS = {"measured": ("base", "async", "small-only"),
                # The paper's own latencies [ms]: on this CPU small models may finish within one
                # 50 ms tick, so measured latency alone would change nothing.
                "paper": {"base": "102", "async": "50", "small-only": "50"}}


@dataclass(frozen=True)
class ReproduceConfig:
    out: str = "runs/reproduce"  # everything produced goes here; stages resume from it
    data: str = "data/train"  # demonstrations
    train_suite: str = "train"
    eval_suite: str = "bench2drive220"
    workers: int = 2
    seeds: int = 3
    epochs: int | None = None  # None: each variant's config
    max_minutes: float | None = None  # wall-clock cap of each training stage; None: each config's
    device: str = "cpu"
    agents_dir: str | None = None  # where checkpoints go and are evaluated from (None: agents/);
    # checkpoints already there are reused unless retrain
    retrain: bool = False
    routes_per_type: int = 6  # demonstrations from the train routes with index < this (0: all 25 per type)
    # Recoveries: expert-dart (its controls perturbed in bursts) on every dart_every-th of those
    # routes, into <data>_dart; the variants (not the encoder) train on both folders. 0: none.
    dart_every: int = 2


def dart_routes(suite: str, per_type: int, every: int) -> list[str]:
    """Every `every`-th route (suite order) of the demonstration routes: those of expert-dart."""
    from eta_bench.scenarios.suites import load_suite

    ids = train_routes(suite, per_type) or [r.route_id for r in load_suite(suite).routes]
    return ids[::every] if every > 0 else []


def train_routes(suite: str, per_type: int) -> list[str] | None:
    """Route ids of `suite` with index < per_type (None: all): the committed checkpoints were
    trained on the first 6 train routes of each of the 44 types (264 routes)."""
    if per_type <= 0:
        return None
    from eta_bench.scenarios.suites import load_suite

    return [r.route_id for r in load_suite(suite).routes if r.index < per_type]


HEARTBEAT_S = 10.0  # [s] how often a running stage writes its wall time so far


def _stage(out: Path, name: str, fn) -> None:
    """Run a stage once: a marker file records that it finished, and its wall time over every
    attempt. While it runs, <name>.partial holds the time so far (rewritten every HEARTBEAT_S and
    when it stops), so an attempt that is killed or fails still counts when the stage resumes."""
    from eta_bench.results import atomic_write_json

    mark = out / "stages" / f"{name}.done"
    if mark.exists():
        print(f"[reproduce] {name}: done before, skipped")
        return
    mark.parent.mkdir(parents=True, exist_ok=True)
    partial = mark.with_suffix(".partial")
    before = json.loads(partial.read_text())["wall_s"] if partial.exists() else 0.0
    t0 = time.perf_counter()

    def so_far() -> float:
        return before + time.perf_counter() - t0

    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(HEARTBEAT_S):
            atomic_write_json(partial, {"wall_s": so_far()})

    heart = threading.Thread(target=beat, name=f"reproduce-{name}", daemon=True)
    print(f"[reproduce] {name} ..." + (f" (resumed after {before:.0f} s)" if before else ""))
    heart.start()
    try:
        fn()
    finally:
        stop.set()
        heart.join()
        wall = so_far()
        atomic_write_json(partial, {"wall_s": wall})
    atomic_write_json(mark, {"wall_s": wall})
    partial.unlink()
    print(f"[reproduce] {name}: {wall:.0f} s")


def reproduce(cfg: ReproduceConfig) -> Path:
    """Run every stage not done before in cfg.out; return the folder of the tables."""
    from eta_bench.agents.eta import AGENTS_DIR, CHECKPOINTS_ENV
    from eta_bench.scenarios.suites import load_suite

    for suite in (cfg.train_suite, cfg.eval_suite):
        load_suite(suite)  # a bad suite fails now, not after an hour of training

    agents_dir = Path(cfg.agents_dir).resolve() if cfg.agents_dir else AGENTS_DIR
    cfg = dataclasses.replace(cfg, agents_dir=str(agents_dir))
    before = os.environ.get(CHECKPOINTS_ENV)
    os.environ[CHECKPOINTS_ENV] = str(agents_dir)  # the evaluations load what was trained here
    try:
        return _reproduce(cfg)
    finally:
        if before is None:
            os.environ.pop(CHECKPOINTS_ENV, None)
        else:
            os.environ[CHECKPOINTS_ENV] = before


def _reproduce(cfg: ReproduceConfig) -> Path:
    from eta_bench.data.collect import collect
    from eta_bench.leaderboard import format_table, load_rows, plot_ds_vs_latency
    from eta_bench.runner import RunConfig, run
    from eta_bench.train import train

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    _stage(out, "collect", lambda: collect(cfg.train_suite, cfg.data, workers=cfg.workers, resume=True,
                                           routes=train_routes(cfg.train_suite, cfg.routes_per_type)))
    data = cfg.data
    if cfg.dart_every > 0:
        dart = f"{cfg.data.rstrip('/')}_dart"
        _stage(out, "collect-dart", lambda: collect(cfg.train_suite, dart, workers=cfg.workers, resume=True,
                                                    agent="expert-dart", routes=dart_routes(
                                                        cfg.train_suite, cfg.routes_per_type, cfg.dart_every)))
        data = [cfg.data, dart]
    enc = Path(cfg.agents_dir) / "encoder_pretrained.pt"
    if cfg.retrain or not enc.exists():
        _stage(out, "train-encoder", lambda: train("encoder", cfg.data, epochs=cfg.epochs,
                                                   device=cfg.device, out_dir=cfg.agents_dir,
                                                   max_minutes=cfg.max_minutes))
    for v in VARIANTS:
        if v == "gt-forecast-test":
            continue  # the async checkpoint, tested with true features
        ckpt = Path(cfg.agents_dir) / f"{v}.pt"
        if ckpt.exists() and not cfg.retrain:
            continue
        _stage(out, f"train-{v}", lambda v=v: train(v, data, epochs=cfg.epochs, device=cfg.device,
                                                     out_dir=cfg.agents_dir, max_minutes=cfg.max_minutes))
    evals = []
    for v in ("expert",) + VARIANTS:
        seeds = cfg.seeds if v in SEEDED else 1
        d = out / "eval" / v
        evals.append(d)
        _stage(out, f"eval-{v}", lambda v=v, d=d, seeds=seeds: run(RunConfig(
            agent=v, suite=cfg.eval_suite, out=str(d), seeds=seeds, workers=cfg.workers,
            resume=True, progress=True)))
    lat_evals = []
    for v in LATENCY_RUNS["measured"]:
        d = out / "eval-latency-measured" / v
        lat_evals.append(d)
        _stage(out, f"eval-{v}-latency-measured", lambda v=v, d=d: run(RunConfig(
            agent=v, suite=cfg.eval_suite, out=str(d), workers=cfg.workers, resume=True,
            latency="measured")))
    for v, ms in LATENCY_RUNS["paper"].items():
        d = out / "eval-latency-paper" / v
        lat_evals.append(d)
        _stage(out, f"eval-{v}-latency-{ms}ms", lambda v=v, d=d, ms=ms: run(RunConfig(
            agent=v, suite=cfg.eval_suite, out=str(d), workers=cfg.workers, resume=True, latency=ms)))
    tables = out / "leaderboard"
    tables.mkdir(exist_ok=True)
    for name, dirs in (("protocol", evals), ("latency", lat_evals)):
        rows = load_rows([str(d) for d in dirs])
        (tables / f"{name}.md").write_text(format_table(rows, "md"))
        (tables / f"{name}.json").write_text(format_table(rows, "json"))
        plot_ds_vs_latency(rows, tables / f"{name}_ds_vs_latency.png")
    print((tables / "protocol.md").read_text())
    stages = {m.stem.removesuffix(".done"): json.loads(m.read_text())["wall_s"]
              for m in sorted((out / "stages").glob("*.done"))}
    (tables / "stage_wall_s.json").write_text(json.dumps(stages, indent=1))
    print(f"[reproduce] wall time of the stages: {sum(stages.values()) / 60:.1f} min "
          f"(per stage: {tables / 'stage_wall_s.json'})")
    return tables
