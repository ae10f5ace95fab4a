"""The ETA agents at run time: the tick of base, async and the ablations (EtaAgent) and of the
blind MLP, and how an agent is made from its name."""
from __future__ import annotations

import contextlib
import functools
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from eta_bench.agents.base import Agent, AgentError, register_agent
from eta_bench.agents.eta.checkpoints import load_checkpoint
from eta_bench.agents.eta.config import (AgentConfig, CheckpointError, VARIANTS, build_model,
                                         checkpoint_dir, load_config)
from eta_bench.agents.eta.controller import WaypointController
from eta_bench.agents.eta.engine import CallRecorder, LargeEncoderEngine
from eta_bench.agents.large_worker import LargeEncoderProcess
from eta_bench.agents.models import prior_residuals, residuals_to_action, traced
from eta_bench.sim.env import Observation


WARMUP_TICKS = 10  # ticks after reset left out of the latency figures


class LearnedAgent(Agent, nn.Module):
    """Shared by the learned agents: config, weights, controller, latency of the critical path."""

    sensors = ("camera",)
    privileged = False

    def __init__(self, cfg: AgentConfig, checkpoint: str | Path | bool | None = None):
        nn.Module.__init__(self)
        self.cfg = cfg
        self.name = cfg.name
        torch.set_num_threads(cfg.runtime.threads)
        self.model = build_model(cfg).eval()
        self.weights = "untrained"
        if checkpoint is not False:
            path = Path(checkpoint) if checkpoint not in (None, True) else \
                checkpoint_dir() / f"{cfg.checkpoint_name}.pt"
            if not path.is_file():
                raise CheckpointError(f"checkpoint {path} not found: train it with "
                                      f"`eta-bench train --agent {cfg.checkpoint_name}`")
            load_checkpoint(path, self.model, cfg)
            self.weights = str(path)
        self.controller = WaypointController(cfg.controller)
        self.predicted_path: np.ndarray | None = None
        self._latency: list[float] = []  # [ms] wall time of the critical path, per tick
        self._cpu: list[float] = []  # [ms] CPU time of the calling thread over the same section

    def reset(self, route=None) -> None:
        self.controller.reset()
        self._latency = []
        self._cpu = []
        self.predicted_path = None

    def last_latency_ms(self) -> float | None:
        return self._latency[-1] if self._latency else None

    def _large_fps(self) -> float | None:
        return None

    def info(self) -> dict:
        t = np.array(self._latency[WARMUP_TICKS:] if len(self._latency) > WARMUP_TICKS else self._latency)
        c = np.array(self._cpu[WARMUP_TICKS:] if len(self._cpu) > WARMUP_TICKS else self._cpu)
        med = float(np.median(t)) if t.size else None
        p95 = float(np.percentile(t, 95)) if t.size else None
        # cpu_ms_median: the critical path's own CPU time (intra-op threads = 1), which other
        # processes competing for the cores do not inflate; wall time is what the runner uses.
        return {"latency_ms_median": med, "latency_ms_p95": p95, "median_ms": med, "p95_ms": p95,
                "cpu_ms_median": float(np.median(c)) if c.size else None,
                "large_encoder_frames_per_s": self._large_fps(),
                "mode": "async" if self.cfg.is_async else "sync",
                "engine": "async" if self.cfg.is_async else "sync",  # the runner overwrites "mode"
                "weights": self.weights}

    # --- batches of routes (the runner's --batch): one forward pass per part for all slots ---
    # The per-route state lives in these attributes; each slot keeps its own copy, swapped in
    # around the per-slot part of act_batch (the controller, the history, the figures).
    _SLOT_STATE = ("slot", "controller", "_latency", "_cpu", "predicted_path")
    slot = 0  # the route slot whose state is in the attributes (0 outside batches)
    # True: act_batch gives each slot the controls act() would, bit for bit. The encoders' batched
    # convolutions are (on CPU, these shapes); the heads' batched matmuls are not (a few 1e-6 off
    # a row's own matmul), so the heads then run row by row, which costs little: they are small.
    batch_exact = True

    def _heads(self, head, inputs: list, n: int) -> torch.Tensor:
        """head(*inputs) on a batch of n: at once, or row by row where batch_exact; each input
        is a tensor of n rows or a list of them."""
        if not self.batch_exact:
            return head(*inputs)
        rows = []
        for i in range(n):
            row = [[t[i:i + 1] for t in x] if isinstance(x, list) else x[i:i + 1] for x in inputs]
            out = head(*row)
            rows.append(out[0] if isinstance(out, tuple) else out)
        return torch.cat(rows)

    def reset_slot(self, slot: int, route=None) -> None:
        self.__dict__.setdefault("_slot_states", {}).pop(slot, None)
        with self._in_slot(slot):
            self.slot = slot
            self.controller = WaypointController(self.cfg.controller)
            self.reset(route)

    @contextlib.contextmanager
    def _in_slot(self, slot: int):
        mine = {k: getattr(self, k) for k in self._SLOT_STATE}
        states = self.__dict__.setdefault("_slot_states", {})
        saved = states.get(slot)
        if saved is not None:
            for k, v in saved.items():
                setattr(self, k, v)
        try:
            yield
        finally:
            states[slot] = {k: getattr(self, k) for k in self._SLOT_STATE}
            for k, v in mine.items():
                setattr(self, k, v)

    def info_slot(self, slot: int) -> dict:
        with self._in_slot(slot):
            return self.info()

    @property
    def predicted_paths(self) -> dict:
        return {k: v["predicted_path"] for k, v in self.__dict__.get("_slot_states", {}).items()}

    def _controls(self, res: torch.Tensor, observations, slots, then=None) -> list:
        """Row i of the batch's residuals through slot i's controller, then `then(i)` in that
        slot; an exception in one slot is that slot's result, the others go on."""
        out = []
        for i, (obs, slot) in enumerate(zip(observations, slots)):
            try:
                with self._in_slot(slot):
                    out.append(self._control(res[i:i + 1], float(obs.speed)))
                    if then is not None:
                        then(i)
            except Exception as exc:
                out.append(exc)
        return out

    def _control(self, res: torch.Tensor, speed: float) -> np.ndarray:
        wp, path = residuals_to_action(res.float())
        wp, path = wp[0].numpy().astype(float), path[0].numpy().astype(float)
        self.predicted_path = wp
        return self.controller(wp, path, speed)


def _inputs(obs: Observation):
    img = torch.from_numpy(np.ascontiguousarray(obs.images["camera"])).permute(2, 0, 1).contiguous()
    speed = torch.tensor([float(obs.speed)], dtype=torch.float32)
    tp = torch.as_tensor(np.asarray(obs.target_points, dtype=np.float32)).reshape(1, 2, 2)
    return img, speed, tp


class EtaAgent(LearnedAgent):
    """Base, async and the ablations. Sync variants run everything in act(). Async variants:

    every frame goes to the f_large worker (runtime.large_worker: a child process, or a thread)
    once the tick's control is computed; at tick t the forecaster reads the cached features of the
    frame of t - delta (10 ticks at 20 Hz) with the conditioning of that tick (the action this
    agent predicted then, speed, target points). Before that frame exists (the first 0.5 s of a
    route) the earliest cached frame stands in, and at the very first tick act() hands frame 0
    over first and waits once for it (left out of the latency: the first ticks are warm-up
    anyway). With runtime.wait_for_past the agent waits, off the clock, for the frame of t - delta;
    without it a lagging worker's newest older frame is used (counted in info()["stale_ticks"]).
    Critical path (timed): frame to tensor, f_small, f_forecast, f_action, controller, handing
    the frame over; the mask head is training-only.
    """

    def __init__(self, cfg: AgentConfig, checkpoint: str | Path | bool | None = None):
        super().__init__(cfg, checkpoint)
        m = self.model
        rt = cfg.runtime
        # The inference parts act() calls, traced where runtime.jit (same outputs, bit for bit).
        parts = self._inference_parts(rt.jit)
        self._parts = list(parts.values())
        self._small, self._forecast, self._action = parts.get("small"), parts.get("forecast"), parts["action"]
        large = parts.get("large", m.large)  # the process worker runs its own copy of f_large
        self.large = CallRecorder(large) if large is not None else None
        self.engine = None
        if cfg.is_async and rt.large_worker == "process":
            e = cfg.model.encoder
            self.engine = LargeEncoderProcess(m.large, m.grid, (3, e.height, e.width), rt.max_batch,
                                              rt.large_threads, rt.large_nice, jit=rt.jit)
        elif cfg.is_async:
            self.engine = LargeEncoderEngine(lambda x: m.pool(self.large(x)), rt.max_batch,
                                             rt.large_threads, rt.large_nice)
        self._history: dict[int, tuple] = {}  # frame key [ms] -> (residuals, speed, target points)
        self.stale_ticks = 0
        self.waited_ms = 0.0
        self.waited_ticks = 0  # ticks that waited for f_large(t - delta) (left out of the latency)
        self._first_key: int | None = None  # [ms] the route's first frame
        self.last_feature_key: int | None = None  # [ms] frame time of the f_large features used

    def _inference_parts(self, jit: bool) -> dict[str, nn.Module]:
        """The parts act() calls in this process, by name ("small", "large", "forecast",
        "action"), each traced for inference (models.traced) when `jit`, on an example of the
        shapes act() passes."""
        m, cfg, feats = self.model, self.cfg, self._features()
        fit = traced if jit else (lambda module, *example: module)
        e = cfg.model.encoder
        g = torch.Generator().manual_seed(0)
        img = torch.randint(0, 256, (1, 3, e.height, e.width), dtype=torch.uint8, generator=g)
        speed, tp = torch.tensor([5.0]), torch.tensor([[[10.0, 0.5], [30.0, 1.0]]])
        parts, visual = {}, []
        with torch.inference_mode():
            if cfg.is_async:
                past = (m.pool(m.large(img)), prior_residuals(speed), speed, tp)
                parts["forecast"] = fit(m.forecaster, *past)
                visual.append(m.forecaster(*past))
            elif feats in ("large", "gt"):
                visual.append(m.pool(m.large(img)))
            if feats in ("small", "async", "gt"):
                parts["small"] = fit(m.small, img)
                visual.append(m.pool(m.small(img)))
        if m.large is not None and (not cfg.is_async or cfg.runtime.large_worker == "thread"):
            parts["large"] = fit(m.large, img)
        parts["action"] = fit(m.action, visual, speed, tp)
        return parts

    def _features(self) -> str:
        """What act() feeds the action model: ModelConfig.features, or "gt" for F at test."""
        return self.cfg.model.features if self.cfg.test_features != "gt" else "gt"

    # Async: the route's f_large stream is the slot's own (engine stream = slot).
    _SLOT_STATE = LearnedAgent._SLOT_STATE + ("_history", "stale_ticks", "waited_ticks", "waited_ms",
                                              "_first_key", "last_feature_key")

    def reset(self, route=None) -> None:
        super().reset(route)
        self._history = {}
        self.stale_ticks = 0
        self.waited_ticks = 0
        self.waited_ms = 0.0
        self._first_key = None
        self.last_feature_key = None
        if self.engine is not None:
            self.engine.reset(self.slot)

    def close(self) -> None:
        if self.engine is not None:
            self.engine.close()
            self.engine = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def _large_fps(self) -> float | None:
        if isinstance(self.engine, LargeEncoderProcess):
            return self.engine.frames_per_s()
        return self.large.frames_per_s() if self.large is not None else None

    def info(self) -> dict:
        d = super().info()
        d["jit"] = all(isinstance(p, torch.jit.ScriptModule) for p in self._parts)
        d["stale_ticks"] = self.stale_ticks
        d["waited_ticks"] = self.waited_ticks
        d["waited_ms_total"] = self.waited_ms
        if self.engine is not None:
            d["large_worker"] = self.cfg.runtime.large_worker
            bs = self.engine.batch_sizes
            d["large_batch_mean"] = float(np.mean(bs)) if bs else None
            d["large_batch_max"] = int(max(bs)) if bs else None
            d["large_frames_dropped"] = self.engine.dropped
        return d

    @torch.inference_mode()
    def act(self, obs: Observation) -> np.ndarray:
        t0, c0 = time.perf_counter(), time.thread_time()
        waited = 0.0
        m = self.model
        img, speed, tp = _inputs(obs)
        key = int(round(obs.time * 1000.0))
        feats = self._features()
        visual = []
        submitted = False
        if self.engine is not None:
            past, waited, submitted = self._past(key, img, speed, tp)
            visual.append(self._forecast(*past))
        elif feats in ("large", "gt"):
            visual.append(m.pool(self.large(img[None])))
        if feats in ("small", "async", "gt"):
            visual.append(m.pool(self._small(img[None])))
        res, _ = self._action(visual, speed, tp)
        ctrl = self._control(res, float(obs.speed))
        if self.engine is not None:
            self._hand_over(key, img, res, speed, tp, submitted)
        self._latency.append(1000.0 * (time.perf_counter() - t0 - waited))
        self._cpu.append(1000.0 * (time.thread_time() - c0))
        self.waited_ms += 1000.0 * waited
        return ctrl

    def _past(self, key: int, img: torch.Tensor, speed: torch.Tensor, tp: torch.Tensor):
        """Async, at the tick of frame `key`: the forecaster's inputs (f_large of the frame of
        t - delta, or the freshest one before it, with that frame's conditioning), the seconds
        waited for them (off the clock), and whether frame `key` went to the worker already."""
        cfg, stream = self.cfg, self.slot
        waited, submitted = 0.0, False
        if self._first_key is None:
            self._first_key = key
        want = key - int(round(cfg.runtime.delta * 1000.0))
        if max(want, self._first_key) >= key:  # the route's first tick needs this very frame
            self.engine.submit(key, img, stream)
            submitted = True
        if isinstance(self.engine, LargeEncoderProcess):
            self.engine.poll()  # take in the results that arrived (on the clock)
        if cfg.runtime.wait_for_past:
            # The frame of t - delta was submitted delta ago in simulated time; the simulator
            # runs faster than real time, so the worker may not have finished it yet, though in
            # real time it would have (it takes far less than delta). Wait, off the clock.
            tw = time.perf_counter()
            if self.engine.wait_key(max(want, self._first_key), stream=stream):
                self.waited_ticks += 1
            waited = time.perf_counter() - tw
        got = self.engine.lookup(want, stream)
        if got is None:
            tw = time.perf_counter()
            self.engine.wait_any(stream=stream)
            waited += time.perf_counter() - tw
            got = self.engine.lookup(want, stream)
        k, past = got
        self.last_feature_key = k
        if k != want and want >= 0:
            self.stale_ticks += 1
        res_p, speed_p, tp_p = self._history.get(k) or self._prior(speed, tp)
        return (past, res_p, speed_p, tp_p), waited, submitted

    def _hand_over(self, key: int, img: torch.Tensor, res: torch.Tensor, speed: torch.Tensor,
                   tp: torch.Tensor, submitted: bool) -> None:
        """Async, once the tick's control is out: keep its conditioning for the tick that reads
        this frame's features, and hand frame `key` to the worker."""
        self._history[key] = (res, speed, tp)
        for old in [h for h in self._history if h < key - 2000 * self.cfg.runtime.delta]:
            del self._history[old]
        if not submitted:
            # Frame t is needed delta from now: f_large starts on it once the control is out, in
            # the slack of the tick, instead of competing with this tick's critical path.
            self.engine.submit(key, img, self.slot)

    @torch.inference_mode()
    def act_batch(self, observations, slots) -> list:
        """act() of every slot at once, one forward pass per part (f_large, f_small, f_forecast,
        f_action) on the stacked frames; async variants read each slot's own f_large stream, and
        the worker encodes the frames of all slots together."""
        m, n = self.model, len(observations)
        inputs = [_inputs(o) for o in observations]
        img = torch.stack([x[0] for x in inputs])
        speed = torch.cat([x[1] for x in inputs])
        tp = torch.cat([x[2] for x in inputs])
        feats = self._features()
        visual = []
        then = None
        if self.engine is not None:
            keys = [int(round(o.time * 1000.0)) for o in observations]
            pasts, submitted = [], []
            for i, slot in enumerate(slots):
                with self._in_slot(slot):
                    past, waited, sub = self._past(keys[i], inputs[i][0], inputs[i][1], inputs[i][2])
                    self.waited_ms += 1000.0 * waited
                pasts.append(past)
                submitted.append(sub)
            past = [torch.cat([p[j] for p in pasts]) for j in range(4)]
            visual.append(self._heads(self._forecast, past, n) if self.batch_exact else self._forecast(*past))

            def then(i: int) -> None:
                self._hand_over(keys[i], inputs[i][0], res[i:i + 1], inputs[i][1], inputs[i][2],
                                submitted[i])
        elif feats in ("large", "gt"):
            visual.append(m.pool(self.large(img)))
        if feats in ("small", "async", "gt"):
            visual.append(m.pool(self._small(img)))
        if self.batch_exact:
            res = self._heads(self._action, [visual, speed, tp], n)
        else:
            res, _ = self._action(visual, speed, tp)
        return self._controls(res, observations, slots, then)

    @staticmethod
    def _prior(speed: torch.Tensor, tp: torch.Tensor):
        """Conditioning of a frame without a predicted action (the first tick)."""
        return prior_residuals(speed), speed, tp


class MlpAgent(LearnedAgent):
    """Blind baseline: no camera."""

    sensors = ()

    @torch.inference_mode()
    def act(self, obs: Observation) -> np.ndarray:
        t0, c0 = time.perf_counter(), time.thread_time()
        speed = torch.tensor([float(obs.speed)])
        tp = torch.as_tensor(np.asarray(obs.target_points, dtype=np.float32)).reshape(1, 2, 2)
        res = self.model(speed, tp, torch.tensor([int(obs.command)]))
        ctrl = self._control(res, float(obs.speed))
        self._latency.append(1000.0 * (time.perf_counter() - t0))
        self._cpu.append(1000.0 * (time.thread_time() - c0))
        return ctrl

    @torch.inference_mode()
    def act_batch(self, observations, slots) -> list:
        """act() of every slot at once: one forward pass on the stacked inputs."""
        speed = torch.tensor([float(o.speed) for o in observations])
        tp = torch.stack([torch.as_tensor(np.asarray(o.target_points, dtype=np.float32)).reshape(2, 2)
                          for o in observations])
        cmd = torch.tensor([int(o.command) for o in observations])
        res = self._heads(self.model, [speed, tp, cmd], len(observations))
        return self._controls(res, observations, slots)


def make_agent(name: str, config: AgentConfig | None = None, checkpoint: str | Path | bool | None = None,
               config_dir: str | Path | None = None) -> LearnedAgent:
    """A variant by name. checkpoint: None = <checkpoint_dir()>/<checkpoint name>.pt
    (CheckpointError if missing), a path, or False for untrained weights (tests, latency benches)."""
    cfg = config or load_config(name, config_dir)
    if cfg.kind == "encoder":
        raise AgentError(f"{name} is the encoder pre-training run, not an agent")
    return (MlpAgent if cfg.kind == "mlp" else EtaAgent)(cfg, checkpoint)


# `--batch` of a run when none is given, by kind of variant: chosen from `eta-bench bench runs`
# and the CPU time of batched runs on this 2-core machine (README, "Batched runs").
DEFAULT_BATCH = {"async": 4, "sync": 4, "mlp": 1}


def default_batch(name: str) -> int:
    cfg = load_config(name)
    return DEFAULT_BATCH["mlp" if cfg.kind == "mlp" else "async" if cfg.is_async else "sync"]


def _factory(name: str):
    return lambda: make_agent(name)


for _name in VARIANTS:
    register_agent(_name, default_batch=functools.partial(default_batch, _name))(_factory(_name))


# --- latency side by side ----------------------------------------------------------------------------
