"""The ETA agents (base, async and the ablations, plus a blind MLP): configs, checkpoints,
inference with f_large off the critical path, the waypoint controller and latency figures."""
from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import hashlib
import json
import math
import os
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from eta_bench.agents import control
from eta_bench.agents.base import Agent, AgentError, register_agent
from eta_bench.agents.large_worker import LargeEncoderProcess, pick_cached, select_batch
from eta_bench.agents.models import (WAYPOINT_DT, ActionConfig, EncoderConfig, EtaModel, ForecastConfig,
                                     MlpModel, ModelConfig, n_params, prior_residuals, residuals_to_action,
                                     traced)
from eta_bench.record import DT
from eta_bench.sim.env import Observation

AGENTS_DIR = Path(__file__).resolve().parents[2] / "agents"  # configs and checkpoints
CHECKPOINTS_ENV = "ETA_BENCH_CHECKPOINTS"  # another folder to load the variants' checkpoints from
PRETRAINED = "encoder_pretrained.pt"  # the one large encoder every variant starts from
WARMUP_TICKS = 10  # ticks after reset left out of the latency figures
CHECKPOINT_FORMAT = 2  # 2: compact (frozen encoder tensors by reference to encoder_pretrained.pt); 1: self-contained
CHECKPOINT_FORMAT_SELF_CONTAINED = 1


def checkpoint_dir() -> Path:
    """Where agents load their checkpoints from: $ETA_BENCH_CHECKPOINTS, else agents/."""
    return Path(os.environ.get(CHECKPOINTS_ENV) or AGENTS_DIR)


# The registered variants, as rows of the paper's tables (id, what changes).
VARIANTS = {
    "base": "f_large on frame t -> action (with action mask)",
    "base-no-mask": "base without the action mask",
    "async": "f_large on t - 0.5 s -> forecaster; f_small on t; mask on small tokens",
    "async-no-forecast-loss": "A: async without the forecasting loss",
    "async-no-small": "B: async without the small model",
    "async-no-mask": "C: async without the action mask",
    "small-only": "D: the small model only",
    "gt-forecast": "E: true f_large(frame t) in place of the forecast, in training and test",
    "gt-forecast-test": "F: async trained, true f_large(frame t) at test",
    "mlp": "blind baseline: speed + target points + command (AD-MLP-like sanity check)",
}


class CheckpointError(AgentError):
    """A checkpoint that is missing, unreadable or does not match its config (one-line message)."""


class ConfigError(AgentError):
    """A bad agent config file; the message names the file and the field."""


# --- configs -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LossConfig:
    forecast: float = 0.5  # weight of the L1 forecast loss (A: 0)
    mask: float = 1.0 / 16  # weight of the action-mask BCE


@dataclass(frozen=True)
class MlpConfig:
    hidden: int = 256
    depth: int = 3


@dataclass(frozen=True)
class TrainConfig:
    """AdamW with linear warm-up then cosine (with restarts every cycle_epochs, 0: one cycle).

    The paper fine-tunes a CLIP ViT with lr 3e-5; our encoder is pre-trained for only a few epochs on
    the demonstrations and the heads start from scratch, so the heads take lr and the encoders
    lr_encoder (higher than the paper's, found to train in the CPU budget).
    """

    epochs: int = 8
    samples_per_epoch: int = 0  # drawn by the bucket-weighted sampler; 0: the dataset's size
    batch_size: int = 32
    lr: float = 3e-4  # heads (action, forecaster, mask)
    lr_encoder: float = 1e-4  # both ViT encoders
    weight_decay: float = 0.01
    warmup_steps: int = 100
    cycle_epochs: int = 0
    min_lr_ratio: float = 0.05  # cosine floor, relative to the peak lr
    grad_clip: float = 1.0
    finetune_large: bool = False  # False: f_large stays as pre-trained (frozen). True: the
    #   paper's full fine-tuning (a GPU's job).
    finetune_small: bool = False  # False: f_small stays the pre-trained encoder's first third.
    #   With both frozen (what fits the 2-core CPU budget) every variant trains only the parts the
    #   paper adds (forecaster, action model, mask head), on tokens from the feature store.
    feature_phases: int = 2  # frames kept in the feature store: offset % past_frames < this
    cache_gb: float = 4.0  # [GB] cap of the frozen f_large feature cache (finetune_small runs)
    max_minutes: float = 45.0  # [min] wall-clock cap of one training run (0: none)
    sampler: str = "balanced"  # bucket weighting (eta_bench.data.buckets.frame_weights): balanced | max
    past_action: str = "predicted"  # what f_forecast reads as the action of t - delta: "predicted",
    #   the model's own prediction for that frame (the paper's conditioning, and what the agent has
    #   at test time), or "expert", the expert's plan of t - delta (a shortcut: that plan already
    #   holds most of the future trajectory, which the agent never has at test time)

    def __post_init__(self):
        for f in ("epochs", "batch_size", "feature_phases"):
            if getattr(self, f) < 1:
                raise ValueError(f"train.{f} must be >= 1, got {getattr(self, f)}")
        if self.past_action not in ("predicted", "expert"):
            raise ValueError(f"train.past_action must be predicted or expert, got {self.past_action!r}")
        if self.sampler not in ("balanced", "max"):
            raise ValueError(f"train.sampler must be balanced or max, got {self.sampler!r}")
        if self.lr <= 0 or self.lr_encoder < 0:
            raise ValueError("train.lr must be > 0 and train.lr_encoder >= 0")


@dataclass(frozen=True)
class ControllerConfig:
    """Waypoints -> (acc, steer). Target speed = |wp1 - wp0| / 0.5 s (released code).

    steer = "path": pure pursuit on the predicted path at control.lookahead(speed) (default: the
    path is speed-independent, so the aim stays well defined when the waypoints bunch up at low
    speed); "pid": PID on the angle to the midpoint of the first two waypoints (released code).
    """

    steer: str = "path"
    speed_kp: float = 1.5  # [1/s] acc [m/s2] per m/s of speed error
    speed_ki: float = 0.3  # on the mean error of the last `window` ticks
    speed_kd: float = 0.0
    steer_kp: float = 2.0  # steering control per rad of aim angle ("pid" only)
    steer_ki: float = 0.3
    steer_kd: float = 0.2
    window: int = 20  # [ticks] PID integral/derivative window (released code: 20)
    brake_speed: float = 0.4  # [m/s] target speeds below this brake
    brake_control: float = -1.0  # acc control when braking (-1 = -5 m/s2)
    acc_max: float = 2.5  # [m/s2]
    dec_max: float = 4.0  # [m/s2] PID deceleration limit (without the brake flag)

    def __post_init__(self):
        if self.steer not in ("path", "pid"):
            raise ValueError(f"controller.steer must be path or pid, got {self.steer!r}")


@dataclass(frozen=True)
class RuntimeConfig:
    threads: int = 1  # torch intra-op threads of the critical path (main thread)
    large_threads: int = 1  # intra-op threads of the f_large worker
    max_batch: int = 8  # frames the worker encodes in one batch at most
    large_nice: int = 10  # niceness of the f_large worker (Linux): under CPU contention the
    #                       critical path keeps its core and the worker falls behind instead
    delta: float = 0.5  # [s] age of the frame f_large sees in the async variants
    large_worker: str = "process"  # where f_large runs in the async variants: "process" (its own
    #   interpreter, so no GIL shared with the critical path) or "thread" (a worker thread)
    wait_for_past: bool = True  # wait (off the latency clock) for f_large(t - delta) when the
    #   simulator outruns the worker; False: use the newest encoded older frame (stale_ticks)
    jit: bool = True  # run the encoders, forecaster and action model as TorchScript traces
    #   (models.traced: bit-identical outputs, less Python per tick); False: eager modules

    def __post_init__(self):
        if self.large_worker not in ("process", "thread"):
            raise ValueError(f"large_worker must be 'process' or 'thread', got {self.large_worker!r}")


@dataclass(frozen=True)
class AgentConfig:
    """One variant: agents/<name>.toml. `model`/`kind`/`mlp` are the architecture a checkpoint must
    match; the rest may change without retraining."""

    name: str
    kind: str = "eta"  # eta | mlp | encoder (the pre-training run)
    checkpoint: str = ""  # checkpoint stem under agents/ ("": the name; F uses "async")
    test_features: str = ""  # "" or "gt": replace the forecast by f_large(frame t) at test (F)
    model: ModelConfig = field(default_factory=ModelConfig)
    mlp: MlpConfig = field(default_factory=MlpConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def __post_init__(self):
        if self.kind not in ("eta", "mlp", "encoder"):
            raise ValueError(f"kind must be eta, mlp or encoder, got {self.kind!r}")
        if self.test_features not in ("", "gt"):
            raise ValueError(f"test_features must be '' or 'gt', got {self.test_features!r}")
        if self.test_features == "gt" and self.model.features not in ("async", "forecast"):
            raise ValueError("test_features = 'gt' needs a forecasting model (features async or forecast)")

    @property
    def checkpoint_name(self) -> str:
        return self.checkpoint or self.name

    @property
    def is_async(self) -> bool:
        """Whether f_large runs off the critical path (on the frame of t - delta)."""
        return self.kind == "eta" and self.model.uses_forecast and self.test_features != "gt"

    def architecture(self) -> dict:
        d = {"kind": self.kind}
        d.update({"model": dataclasses.asdict(self.model)} if self.kind != "mlp"
                 else {"mlp": dataclasses.asdict(self.mlp)})
        return d

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_SECTIONS = {"model": ModelConfig, "mlp": MlpConfig, "loss": LossConfig, "train": TrainConfig,
             "controller": ControllerConfig, "runtime": RuntimeConfig}
_MODEL_SUB = {"encoder": EncoderConfig, "action": ActionConfig, "forecast": ForecastConfig}


def _build(cls, d: dict, where: str):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    return cls(**d)


def config_from_dict(d: dict, where: str = "config") -> AgentConfig:
    """An AgentConfig from the nested dict of a TOML file or a saved resolved config."""
    d = dict(d)
    try:
        top = dict(d.pop("agent", {}))
        for k in ("name", "kind", "checkpoint", "test_features"):
            if k in d:
                top[k] = d.pop(k)
        kw = {}
        for sec, cls in _SECTIONS.items():
            if sec not in d:
                continue
            sub = dict(d.pop(sec))
            if sec == "model":
                for k, c in _MODEL_SUB.items():
                    if k in sub:
                        sub[k] = _build(c, sub[k], f"{where} [model.{k}]")
            kw[sec] = _build(cls, sub, f"{where} [{sec}]")
        if d:
            raise ConfigError(f"{where}: unknown section(s) {', '.join(sorted(d))}")
        return _build(AgentConfig, {**top, **kw}, f"{where} [agent]")
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{where}: {exc}") from None


def load_config(name: str, config_dir: str | Path | None = None) -> AgentConfig:
    """agents/<name>.toml, resolved."""
    path = Path(config_dir or AGENTS_DIR) / f"{name}.toml"
    if not path.is_file():
        raise ConfigError(f"no config {path} (variants: {', '.join(VARIANTS)}, encoder)")
    with open(path, "rb") as f:
        d = tomllib.load(f)
    d.setdefault("agent", {}).setdefault("name", name)
    return config_from_dict(d, str(path))


def tiny(cfg: AgentConfig, **train) -> AgentConfig:
    """The same variant shrunk for tests: 6-block 32-wide encoder, 2-layer 32-wide action model."""
    m = cfg.model
    model = dataclasses.replace(
        m, encoder=dataclasses.replace(m.encoder, dim=32, depth=6, heads=2),
        action=ActionConfig(dim=32, depth=2, heads=2), forecast=ForecastConfig(depth=2, heads=2, mlp_ratio=2.0))
    tr = dataclasses.replace(cfg.train, **{"batch_size": 8, "warmup_steps": 2, "max_minutes": 0.0, **train})
    return dataclasses.replace(cfg, model=model, mlp=MlpConfig(hidden=32, depth=2), train=tr)


# --- checkpoints ---------------------------------------------------------------------------------------

def build_model(cfg: AgentConfig) -> nn.Module:
    if cfg.kind == "mlp":
        return MlpModel(cfg.mlp.hidden, cfg.mlp.depth)
    return EtaModel(cfg.model)


def save_checkpoint(path: str | Path, model: nn.Module, cfg: AgentConfig, extra: dict | None = None,
                    encoder: str | Path | None = "auto") -> Path:
    """fp16 state dict + the architecture it belongs to, written atomically (temp + os.replace).

    Compact format: the tensors of the encoders ("large.*", "small.*") that are bit-identical to those of
    the shared pre-trained encoder file are not stored; the checkpoint records a reference to that
    file instead (its name and encoder_digest), and load_checkpoint fills them from it, looked up
    beside the checkpoint. encoder: "auto" = <checkpoint dir>/encoder_pretrained.pt where it exists,
    a path (it must lie beside the checkpoint, else the checkpoint stays self-contained), or None
    (self-contained). Trained tensors (heads, a fine-tuned f_small or f_large) are stored.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: (v.detach().cpu().half() if v.is_floating_point() else v.detach().cpu())
          for k, v in model.state_dict().items()}
    ck = {"format": CHECKPOINT_FORMAT_SELF_CONTAINED, "name": cfg.name, "architecture": cfg.architecture(),
          "config": cfg.to_dict(), "extra": extra or {}, "state_dict": sd}
    enc = path.parent / PRETRAINED if encoder == "auto" else (Path(encoder) if encoder is not None else None)
    if enc is not None and (encoder != "auto" or enc.is_file()):
        if not enc.is_file():
            raise CheckpointError(f"cannot save {path} against the pre-trained encoder {enc}: not found")
        if enc.resolve().parent == path.resolve().parent and enc.resolve() != path.resolve():
            ck = _compact(ck, enc, path)
    _atomic_save(ck, path)
    return path


_SHARED = ("large.", "small.")  # encoders that may hold the pre-trained tensors (small: its first third)


def encoder_digest(state_dict: dict) -> str:
    """sha256 over the tensors of a state dict (sorted keys, dtype, shape and raw bytes): the
    content hash a compact checkpoint records of its pre-trained encoder."""
    h = hashlib.sha256()
    for k in sorted(state_dict):
        v = state_dict[k].detach().cpu().contiguous()
        h.update(f"{k}\0{v.dtype}\0{tuple(v.shape)}\0".encode())
        h.update(v.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    if a.dtype != b.dtype or tuple(a.shape) != tuple(b.shape):
        return False
    return torch.equal(a.contiguous().reshape(-1).view(torch.uint8), b.contiguous().reshape(-1).view(torch.uint8))


def _read_encoder(ck_path: Path, enc: Path) -> dict:
    if not enc.is_file():
        raise CheckpointError(f"checkpoint {ck_path} refers to the pre-trained encoder {enc}, which is missing "
                              f"(keep {enc.name} beside the checkpoint)")
    try:
        return _read(enc)["state_dict"]
    except CheckpointError as exc:
        raise CheckpointError(f"checkpoint {ck_path} refers to the pre-trained encoder {enc}: {exc}") from None


def _compact(ck: dict, enc: Path, path: Path) -> dict:
    """ck (self-contained, fp16) without the f_large / f_small tensors that the encoder file holds bit for bit."""
    sd = ck["state_dict"]
    pre = _read_encoder(path, enc)
    keys = [k for k in sd if k.startswith(_SHARED) and k.split(".", 1)[1] in pre
            and _same_bits(sd[k], pre[k.split(".", 1)[1]])]
    if not keys:
        return ck
    drop = set(keys)
    return {**ck, "format": CHECKPOINT_FORMAT,
            "encoder_ref": {"file": enc.name, "sha256": encoder_digest(pre), "keys": keys},
            "state_dict": {k: v for k, v in sd.items() if k not in drop}}


def _full_state(path: Path, ck: dict) -> dict:
    """The checkpoint's complete fp16 state dict: a compact one's referenced tensors filled from its
    encoder file (beside it), after checking that file's content hash."""
    ref = ck.get("encoder_ref")
    if not ref:
        return ck["state_dict"]
    enc = path.parent / ref["file"]
    pre = _read_encoder(path, enc)
    got = encoder_digest(pre)
    if got != ref["sha256"]:
        raise CheckpointError(f"checkpoint {path} was saved against a different pre-trained encoder than {enc} "
                              f"(sha256 {ref['sha256'][:12]} recorded, {got[:12]} found): restore that "
                              f"{ref['file']} or retrain {path.stem}")
    sd = dict(ck["state_dict"])
    for k in ref["keys"]:  # "large.<key>" / "small.<key>" -> the encoder's <key>
        sd[k] = pre[k.split(".", 1)[1]]
    return sd


def checkpoint_state(path: str | Path) -> dict:
    """The complete fp16 state dict stored in (or referenced by) a checkpoint of either format."""
    path = Path(path)
    return _full_state(path, _read(path))


def _atomic_save(obj: dict, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def compact_checkpoint(path: str | Path) -> dict:
    """Rewrite a self-contained checkpoint in the compact format (see save_checkpoint) against the
    encoder_pretrained.pt beside it, atomically (temp file + os.replace) and only after checking that
    the compact file loads back to bit-identical state tensors. Returns {"path", "status",
    "bytes_before", "bytes_after", "dropped"}; status: "compacted", "already compact",
    "not a variant" (the pre-trained encoder itself) or "nothing shared" (no f_large, or fine-tuned)."""
    path = Path(path)
    ck = _read(path)
    before = path.stat().st_size
    row = {"path": str(path), "bytes_before": before, "bytes_after": before, "dropped": 0}
    if ck.get("encoder_ref"):
        _full_state(path, ck)  # still resolves against its encoder
        return {**row, "status": "already compact"}
    if ck.get("name") == "encoder" or "encoder" in ck["architecture"]:
        return {**row, "status": "not a variant"}
    if not any(k.startswith(_SHARED) for k in ck["state_dict"]):
        return {**row, "status": "nothing shared"}
    enc = path.parent / PRETRAINED
    if not enc.is_file():
        raise CheckpointError(f"cannot compact {path}: no pre-trained encoder {enc} beside it")
    new = _compact(ck, enc, path)
    if not new.get("encoder_ref"):
        return {**row, "status": "nothing shared"}
    old_sd = ck["state_dict"]
    tmp = path.with_name(f".{path.name}.{os.getpid()}.compact.tmp")
    try:
        torch.save(new, tmp)
        back = _read(tmp)
        sd = _full_state(path, back)  # resolved as if it were at `path`
        bad = sorted(set(sd) ^ set(old_sd)) or [k for k in old_sd if not _same_bits(sd[k], old_sd[k])]
        if bad or {k: v for k, v in back.items() if k not in ("format", "encoder_ref", "state_dict")} != \
                {k: v for k, v in ck.items() if k not in ("format", "encoder_ref", "state_dict")}:
            raise CheckpointError(f"compacting {path} would change it (first differing: {bad[:3] or 'metadata'}); "
                                  f"left as it was")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return {**row, "status": "compacted", "bytes_after": path.stat().st_size,
            "dropped": len(new["encoder_ref"]["keys"])}


def _diff(a, b, prefix="") -> str | None:
    """The first field where two nested dicts differ, as 'path: x in the checkpoint but y in the config'."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{prefix}{k}: {'missing' if k not in a else a[k]!r} in the checkpoint but " \
                       f"{'missing' if k not in b else b[k]!r} in the config"
            d = _diff(a[k], b[k], f"{prefix}{k}.")
            if d:
                return d
        return None
    if a != b and not (isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and list(a) == list(b)):
        return f"{prefix.rstrip('.')}: {a!r} in the checkpoint but {b!r} in the config"
    return None


def _read(path: Path) -> dict:
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path} is unreadable: {type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
    if not isinstance(ck, dict) or "state_dict" not in ck or "architecture" not in ck:
        raise CheckpointError(f"checkpoint {path} is not an eta-bench checkpoint (no architecture/state_dict)")
    if ck.get("format", 1) > CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path} has format {ck['format']}, newer than this code's "
                              f"{CHECKPOINT_FORMAT}: update eta-bench")
    return ck


def load_checkpoint(path: str | Path, model: nn.Module, cfg: AgentConfig) -> dict:
    """Load weights into `model` from a checkpoint of either format (self-contained, or compact:
    f_large filled from the referenced encoder_pretrained.pt beside it, its hash checked);
    CheckpointError (one line) when they do not match `cfg` or the encoder file is missing or
    different. Returns the checkpoint dict with the complete state dict."""
    path = Path(path)
    ck = _read(path)
    d = _diff(ck["architecture"], cfg.architecture())
    if d:
        raise CheckpointError(f"checkpoint {path} does not match config {cfg.name}: {d}")
    ck = {**ck, "state_dict": _full_state(path, ck)}
    _load_state(path, model, ck["state_dict"])
    return ck


def _load_state(path: Path, model: nn.Module, sd: dict) -> None:
    own = model.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    if missing or unexpected:
        raise CheckpointError(f"checkpoint {path} does not match its model: "
                              f"missing {missing[:3]}, unexpected {unexpected[:3]}")
    for k, v in sd.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise CheckpointError(f"checkpoint {path} does not match its model: {k} has shape "
                                  f"{tuple(v.shape)} in the checkpoint but {tuple(own[k].shape)} in the model")
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in sd.items()})


def save_encoder(path: str | Path, encoder: nn.Module, enc_cfg: EncoderConfig, extra: dict | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: v.detach().cpu().half() for k, v in encoder.state_dict().items()}
    torch.save({"format": CHECKPOINT_FORMAT_SELF_CONTAINED, "name": "encoder",
                "architecture": {"encoder": dataclasses.asdict(enc_cfg)}, "extra": extra or {},
                "state_dict": sd}, path)
    return path


def load_encoder_state(path: str | Path, enc_cfg: EncoderConfig) -> dict:
    """The pre-trained large encoder's state dict (float32), checked against enc_cfg."""
    path = Path(path)
    ck = _read(path)
    d = _diff(ck["architecture"], {"encoder": dataclasses.asdict(enc_cfg)})
    if d:
        raise CheckpointError(f"pre-trained encoder {path} does not match the config: {d}")
    return {k: v.float() for k, v in ck["state_dict"].items()}


# --- the controller ----------------------------------------------------------------------------------

class PID:
    """PID with the integral and derivative over a window of recent errors (released code's)."""

    def __init__(self, kp: float, ki: float, kd: float, window: int):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.errors = collections.deque([0.0] * window, maxlen=window)

    def step(self, error: float) -> float:
        self.errors.append(error)
        integral = float(np.mean(self.errors))
        derivative = self.errors[-1] - self.errors[-2] if len(self.errors) > 1 else 0.0
        return self.kp * error + self.ki * integral + self.kd * derivative


class WaypointController:
    """Predicted waypoints and path (ego frame, x forward, y right) -> (acc, steer) in [-1, 1]."""

    def __init__(self, cfg: ControllerConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        c = self.cfg
        self.speed_pid = PID(c.speed_kp, c.speed_ki, c.speed_kd, c.window)
        self.steer_pid = PID(c.steer_kp, c.steer_ki, c.steer_kd, c.window)

    def target_speed(self, waypoints: np.ndarray) -> float:
        return float(np.linalg.norm(waypoints[1] - waypoints[0]) / WAYPOINT_DT)

    def __call__(self, waypoints: np.ndarray, path: np.ndarray, speed: float) -> np.ndarray:
        c = self.cfg
        v_target = self.target_speed(waypoints)
        acc_ms2 = float(np.clip(self.speed_pid.step(v_target - speed), -c.dec_max, c.acc_max))
        acc = c.brake_control if v_target < c.brake_speed else control.accel_control(acc_ms2)
        if c.steer == "pid":
            aim = 0.5 * (waypoints[0] + waypoints[1])
            angle = math.atan2(aim[1], aim[0]) if np.hypot(*aim) > 0.5 else 0.0  # [rad] y right: > 0 right
            steer = self.steer_pid.step(angle)
        else:
            pts = np.concatenate([np.zeros((1, 2)), path], 0)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            if s[-1] < 1e-3:
                steer = 0.0
            else:
                steer = control.pursuit_steer(control.point_ahead(pts, s, 0.0, control.lookahead(speed)))
        return np.clip(np.nan_to_num(np.array([acc, steer], dtype=float)), -1.0, 1.0)


# --- f_large off the critical path ---------------------------------------------------------------------

class CallRecorder(nn.Module):
    """Wraps an encoder; every call records (thread id, batch size, seconds). Tests use it to show
    that the critical path never calls f_large, and that the worker batches frames."""

    def __init__(self, module: nn.Module, keep: int = 100_000):
        super().__init__()
        self.module = module
        self.calls: collections.deque = collections.deque(maxlen=keep)
        self._lock = threading.Lock()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t0 = time.perf_counter()
        y = self.module(x)
        with self._lock:
            self.calls.append((threading.get_ident(), int(x.shape[0]), time.perf_counter() - t0))
        return y

    def frames_per_s(self) -> float | None:
        with self._lock:
            calls = list(self.calls)
        busy = sum(c[2] for c in calls)
        return sum(c[1] for c in calls) / busy if busy > 0 else None


class LargeEncoderEngine:
    """A worker thread that encodes queued frames with f_large, several at once when several wait,
    into a feature cache keyed by frame time [ms] (runtime.large_worker = "thread"; the default is
    the child process of eta_bench.agents.large_worker). torch releases the GIL inside its ops, so
    the worker computes on another core, but its Python between ops contends with the critical path.

    Frames that can no longer be the freshest usable one for any tick are dropped unencoded, so the
    worker never falls behind by more than a batch. `stream`: one per route slot of a batched run
    (its own frame times, route and cache); waiting frames of all streams are encoded together.
    """

    def __init__(self, encode: Callable[[torch.Tensor], torch.Tensor], max_batch: int = 8, threads: int = 1,
                 nice: int = 0):
        self.encode, self.max_batch, self.threads, self.nice = encode, max_batch, threads, nice
        self._cv = threading.Condition()
        self._queue: collections.deque = collections.deque()  # (stream, epoch, key, image (3, H, W))
        self._caches: dict[int, dict[int, torch.Tensor]] = collections.defaultdict(dict)  # by stream
        # frames older than the newest one at or before a stream's wanted key are useless
        self._wants: dict[int, float] = collections.defaultdict(lambda: -math.inf)
        self._epochs: dict[int, int] = collections.defaultdict(int)
        self._stop = False
        self.batch_sizes: list[int] = []
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="eta-large-encoder", daemon=True)
        self._thread.start()

    def reset(self, stream: int = 0) -> None:
        """A new route on `stream`: frame times restart; in-flight results of its old route are
        discarded."""
        with self._cv:
            self._epochs[stream] += 1
            kept = [item for item in self._queue if item[0] != stream]
            self._queue.clear()
            self._queue.extend(kept)
            self._caches[stream].clear()
            self._wants[stream] = -math.inf

    def submit(self, key: int, image: torch.Tensor, stream: int = 0) -> None:
        with self._cv:
            self._queue.append((stream, self._epochs[stream], key, image))
            self._cv.notify_all()

    def lookup(self, want: int, stream: int = 0) -> tuple[int, torch.Tensor] | None:
        """The features of frame `want`; else the newest frame before it; else the earliest one
        cached (the first ticks of a route); None if nothing is cached yet."""
        with self._cv:
            self._wants[stream] = max(self._wants[stream], want)
            return pick_cached(self._caches[stream], want)

    def wait_any(self, timeout: float = 60.0, stream: int = 0) -> None:
        """Block until some frame of this route is encoded (only the very first tick does this)."""
        with self._cv:
            cache = self._caches[stream]
            if not self._cv.wait_for(lambda: bool(cache) or self._stop, timeout):
                raise RuntimeError(f"f_large worker produced nothing in {timeout:.0f} s")

    def wait_key(self, key: int, timeout: float = 60.0, stream: int = 0) -> bool:
        """Block until the frame `key` (submitted earlier) is encoded; False if it already was."""
        with self._cv:
            self._wants[stream] = max(self._wants[stream], key)
            cache = self._caches[stream]
            if key in cache:
                return False
            if not self._cv.wait_for(lambda: key in cache or self._stop, timeout):
                raise RuntimeError(f"f_large worker did not encode frame {key} ms in {timeout:.0f} s")
            return True

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=10.0)

    def _take(self) -> list[tuple[int, int, torch.Tensor]]:
        batch, dropped = select_batch(self._queue, self._epochs, self._wants, self.max_batch)
        self.dropped += dropped
        return batch

    def _run(self) -> None:
        torch.set_num_threads(self.threads)
        if self.nice and hasattr(os, "setpriority"):
            try:  # this thread only: Linux applies PRIO_PROCESS to a thread id
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
            except OSError:
                pass
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._queue or self._stop)
                if self._stop:
                    return
                batch = [(st, self._epochs[st], k, img) for st, k, img in self._take()]
            if not batch:
                continue
            with torch.inference_mode():
                feats = self.encode(torch.stack([img for *_, img in batch]))
            with self._cv:
                self.batch_sizes.append(len(batch))
                for (st, epoch, k, _), f in zip(batch, feats):
                    if epoch == self._epochs[st]:
                        self._caches[st][k] = f[None]
                self._cv.notify_all()


# --- the agents -----------------------------------------------------------------------------------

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


if __name__ == "__main__":
    import sys

    sys.exit(_main(sys.argv[1:]))
