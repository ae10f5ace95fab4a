"""The ETA agents' configs: the variants, their TOML files and the model they build."""
from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from torch import nn

from eta_bench.agents.base import AgentError
from eta_bench.agents.models import (ActionConfig, EncoderConfig, EtaModel, ForecastConfig, MlpModel,
                                     ModelConfig)


AGENTS_DIR = Path(__file__).resolve().parents[3] / "agents"  # configs and checkpoints
CHECKPOINTS_ENV = "ETA_BENCH_CHECKPOINTS"  # another folder to load the variants' checkpoints from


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
    frame_period: int = 1  # runs that read images: train on the frames at offset % this == 0 of
    #   each route (their t - 0.5 s frame then is one too), and keep only their images in memory
    speed_dropout: float = 0.0  # probability per sample that f_action reads speed 0 in training
    #   (against inertia: "standing still" must then come from the camera; at test it reads the speed)
    scratch_weight: float = 1.0  # sampling weight of the accel_from_scratch bucket (the paper: 1)
    # Sampling weight of the hazard_front and swerving buckets (something in the ego lane ahead;
    # the expert leaving its lane around it): 1 as the paper.
    hazard_weight: float = 1.0
    max_minutes: float = 45.0  # [min] wall-clock cap of one training run (0: none)
    sampler: str = "balanced"  # bucket weighting (eta_bench.data.buckets.frame_weights): balanced | max
    past_action: str = "predicted"  # what f_forecast reads as the action of t - delta: "predicted",
    #   the model's own prediction for that frame (the paper's conditioning, and what the agent has
    #   at test time), or "expert", the expert's plan of t - delta (a shortcut: that plan already
    #   holds most of the future trajectory, which the agent never has at test time)

    def __post_init__(self):
        for f in ("epochs", "batch_size", "feature_phases", "frame_period"):
            if getattr(self, f) < 1:
                raise ValueError(f"train.{f} must be >= 1, got {getattr(self, f)}")
        if self.past_action not in ("predicted", "expert"):
            raise ValueError(f"train.past_action must be predicted or expert, got {self.past_action!r}")
        if self.sampler not in ("balanced", "max"):
            raise ValueError(f"train.sampler must be balanced or max, got {self.sampler!r}")
        if not 0.0 <= self.speed_dropout <= 1.0:
            raise ValueError(f"train.speed_dropout must be in [0, 1], got {self.speed_dropout}")
        if self.scratch_weight < 0:
            raise ValueError(f"train.scratch_weight must be >= 0, got {self.scratch_weight}")
        if self.hazard_weight < 0:
            raise ValueError(f"train.hazard_weight must be >= 0, got {self.hazard_weight}")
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
