"""The ETA models in torch: ViT encoders, 2x2 pooling, forecaster, causal action model, mask head."""
from __future__ import annotations

import copy
import math
import warnings
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

N_WAYPOINTS = 10  # future positions, 0.5 s apart
N_PATH = 20  # path points, 1 m apart
WAYPOINT_DT = 0.5  # [s] between predicted waypoints
POS_SCALE = 10.0  # [m] positions are divided by this before they enter a network
SPEED_SCALE = 10.0  # [m/s]
IMAGE_MEAN, IMAGE_STD = 0.45, 0.25  # uint8 frames / 255 are normalised with these

# What the action model sees as visual tokens, per variant:
#   large    f_large(frame t)                                   (base)
#   small    f_small(frame t)                                   (D)
#   async    f_forecast(f_large(t - 0.5 s), c_past) ; f_small(t) (async, A, C)
#   forecast f_forecast(f_large(t - 0.5 s), c_past)             (B)
#   gt       f_large(frame t) ; f_small(t)                      (E; F at test)
FEATURES = ("large", "small", "async", "forecast", "gt")
MASK_ON = ("large", "small", "forecast", "none")


@dataclass(frozen=True)
class EncoderConfig:
    """ViT on (3, height, width) frames; patch x patch px patches."""

    height: int = 128  # [px]
    width: int = 256  # [px]
    patch: int = 16  # [px]
    dim: int = 256
    depth: int = 12  # blocks of the large encoder; the small one keeps the first depth // 3
    heads: int = 4
    mlp_ratio: float = 4.0

    def __post_init__(self):
        if self.height % self.patch or self.width % self.patch:
            raise ValueError(f"image {self.height}x{self.width} is not a whole number of {self.patch}-px patches")
        if self.dim % self.heads:
            raise ValueError(f"encoder dim {self.dim} is not divisible by heads {self.heads}")
        if self.depth % 3:
            raise ValueError(f"encoder depth {self.depth} must be a multiple of 3 (small = first third)")
        if (self.height // self.patch) % 2 or (self.width // self.patch) % 2:
            raise ValueError("the patch grid must have even sides for 2x2 pooling")

    @property
    def grid(self) -> tuple[int, int]:
        return self.height // self.patch, self.width // self.patch

    @property
    def small_depth(self) -> int:
        return self.depth // 3


@dataclass(frozen=True)
class ActionConfig:
    """Decoder-only (causal) transformer from scratch, pre-norm, with learned action queries."""

    dim: int = 128
    depth: int = 3
    heads: int = 4
    mlp_ratio: float = 4.0

    def __post_init__(self):
        if self.dim % self.heads:
            raise ValueError(f"action dim {self.dim} is not divisible by heads {self.heads}")


@dataclass(frozen=True)
class ForecastConfig:
    """2-layer transformer encoder over the past (pooled) large tokens + conditioning."""

    depth: int = 2
    heads: int = 4
    mlp_ratio: float = 2.0


@dataclass(frozen=True)
class ModelConfig:
    features: str = "large"  # one of FEATURES
    mask_on: str = "large"  # one of MASK_ON: which tokens the action-mask head reads
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    forecast: ForecastConfig = field(default_factory=ForecastConfig)

    def __post_init__(self):
        if self.features not in FEATURES:
            raise ValueError(f"features must be one of {FEATURES}, got {self.features!r}")
        if self.mask_on not in MASK_ON:
            raise ValueError(f"mask_on must be one of {MASK_ON}, got {self.mask_on!r}")
        available = {"large": {"large"}, "small": {"small"}, "async": {"small", "forecast"},
                     "forecast": {"forecast"}, "gt": {"small", "large"}}[self.features]
        if self.mask_on != "none" and self.mask_on not in available:
            raise ValueError(f"mask_on={self.mask_on!r} but features={self.features!r} has only {sorted(available)}")
        if self.encoder.dim % self.forecast.heads:
            raise ValueError(f"encoder dim {self.encoder.dim} is not divisible by forecast heads {self.forecast.heads}")

    @property
    def uses_large(self) -> bool:
        return self.features in ("large", "async", "forecast", "gt")

    @property
    def uses_small(self) -> bool:
        return self.features in ("small", "async", "gt")

    @property
    def uses_forecast(self) -> bool:
        return self.features in ("async", "forecast")


# --- building blocks -------------------------------------------------------------------------------

class Block(nn.Module):
    """Pre-norm transformer block: x + attn(ln(x)), x + mlp(ln(x)); causal when asked."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0, causal: bool = False):
        super().__init__()
        self.heads, self.causal = heads, causal
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Shape: (B, N, D)
        b, n, d = x.shape
        q, k, v = self.qkv(self.norm1(x)).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        a = F.scaled_dot_product_attention(q, k, v, is_causal=self.causal)
        x = x + self.proj(a.transpose(1, 2).reshape(b, n, d))
        return x + self.mlp(self.norm2(x))


class ViT(nn.Module):
    """Patch embedding + learned position embedding + pre-norm blocks + final norm.

    Returns the patch tokens, Shape: (B, rows * cols, dim), row-major over the patch grid.
    """

    def __init__(self, cfg: EncoderConfig, depth: int | None = None):
        super().__init__()
        self.cfg = cfg
        self.patch_embed = nn.Conv2d(3, cfg.dim, cfg.patch, stride=cfg.patch)
        rows, cols = cfg.grid
        self.pos_embed = nn.Parameter(torch.randn(1, rows * cols, cfg.dim) * 0.02)
        self.blocks = nn.ModuleList(Block(cfg.dim, cfg.heads, cfg.mlp_ratio)
                                    for _ in range(cfg.depth if depth is None else depth))
        self.norm = nn.LayerNorm(cfg.dim)

    def forward(self, images: torch.Tensor, n_blocks: int | None = None) -> torch.Tensor:
        x = self.patch_embed(normalize_images(images)).flatten(2).transpose(1, 2) + self.pos_embed
        for blk in self.blocks[:n_blocks]:
            x = blk(x)
        return self.norm(x)

    def forward_prefix(self, images: torch.Tensor, n_prefix: int) -> tuple[torch.Tensor, torch.Tensor]:
        """One pass -> (tokens of the first n_prefix blocks, tokens of all blocks), both through the
        final norm: what truncated(n_prefix) and this encoder return, computed together."""
        x = self.patch_embed(normalize_images(images)).flatten(2).transpose(1, 2) + self.pos_embed
        early = self.norm(x) if n_prefix == 0 else None
        for i, blk in enumerate(self.blocks):
            x = blk(x)
            if i + 1 == n_prefix:
                early = self.norm(x)
        return early, self.norm(x)

    def truncated(self, n_blocks: int) -> "ViT":
        """A copy made of the first n_blocks blocks (and the stem and final norm)."""
        small = ViT(self.cfg, depth=n_blocks)
        sd = {k: v for k, v in self.state_dict().items()
              if not k.startswith("blocks.") or int(k.split(".")[1]) < n_blocks}
        small.load_state_dict(copy.deepcopy(sd))
        return small


def normalize_images(images: torch.Tensor) -> torch.Tensor:
    """uint8 (B, 3, H, W) frames -> normalised float; float input is taken as already in [0, 1]."""
    x = images.float() / 255.0 if images.dtype == torch.uint8 else images
    return (x - IMAGE_MEAN) / IMAGE_STD


def pool2x2(tokens: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Average-pool patch tokens 2x2 over the grid. Shape: (B, R*C, D) -> (B, R/2 * C/2, D)."""
    b, n, d = tokens.shape
    rows, cols = grid
    x = tokens.transpose(1, 2).reshape(b, d, rows, cols)
    return F.avg_pool2d(x, 2).flatten(2).transpose(1, 2)


def action_to_residuals(waypoints: torch.Tensor, path: torch.Tensor) -> torch.Tensor:
    """(B, 10, 2), (B, 20, 2) absolute ego-frame points -> (B, 30, 2) consecutive differences
    (each series starts from the ego origin)."""
    def diff(p):
        return torch.diff(p, dim=1, prepend=torch.zeros_like(p[:, :1]))

    return torch.cat([diff(waypoints), diff(path)], 1)


def residuals_to_action(res: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 30, 2) residuals -> waypoints (B, 10, 2), path (B, 20, 2) by cumulative sums."""
    return res[:, :N_WAYPOINTS].cumsum(1), res[:, N_WAYPOINTS:].cumsum(1)


def prior_residuals(speed: torch.Tensor) -> torch.Tensor:
    """The conditioning of a frame that has no predicted action yet (a route's first tick, or a
    training frame whose t - delta prediction does not exist yet): straight ahead at the current
    speed. speed (B,) [m/s] -> residuals (B, 30, 2)."""
    v = speed.float().reshape(-1)
    wp = torch.zeros(len(v), N_WAYPOINTS, 2)
    wp[:, :, 0] = v[:, None] * WAYPOINT_DT * torch.arange(1, N_WAYPOINTS + 1)
    path = torch.zeros(len(v), N_PATH, 2)
    path[:, :, 0] = torch.arange(N_PATH, dtype=torch.float32) + 2.5
    return action_to_residuals(wp, path)


def conditioning(speed: torch.Tensor, target_points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Scaled speed (B, 1) and target points (B, 2, 2)."""
    return speed.float().reshape(-1, 1) / SPEED_SCALE, target_points.float().reshape(-1, 2, 2) / POS_SCALE


# --- the three trainable heads -----------------------------------------------------------------------

class Forecaster(nn.Module):
    """Predicts the (pooled) large tokens of frame t from those of t - 0.5 s and the conditioning
    at t - 0.5 s (the action predicted then, speed, target points).

    batch_first=True: the released code left it out, so its encoder attended across the batch.
    """

    COND = 2 * (N_WAYPOINTS + N_PATH) + 1 + 4  # action residuals, speed, target points

    def __init__(self, dim: int, n_tokens: int, cfg: ForecastConfig):
        super().__init__()
        self.inp = nn.Linear(dim + self.COND, dim)
        self.pos_embed = nn.Parameter(torch.randn(1, n_tokens, dim) * 0.02)
        layer = nn.TransformerEncoderLayer(dim, cfg.heads, int(dim * cfg.mlp_ratio), dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.depth, enable_nested_tensor=False)
        self.out = nn.Linear(dim, dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, tokens_past: torch.Tensor, action_past: torch.Tensor, speed_past: torch.Tensor,
                target_points_past: torch.Tensor) -> torch.Tensor:
        # tokens_past Shape: (B, N, D); action_past: (B, 30, 2) residuals in [m]
        s, tp = conditioning(speed_past, target_points_past)
        cond = torch.cat([action_past.flatten(1) / POS_SCALE, s, tp.flatten(1)], 1)
        x = torch.cat([tokens_past, cond[:, None].expand(-1, tokens_past.shape[1], -1)], 2)
        h = self.encoder(self.inp(x) + self.pos_embed)
        return tokens_past + self.out(h)  # a change of the past tokens: zero at init


class ActionModel(nn.Module):
    """Causal transformer over [visual tokens; speed token; 2 target-point tokens; 30 queries];
    each query's output is one residual (2,) of the waypoints (10) then the path (20)."""

    def __init__(self, cfg: ActionConfig, visual_dims: list[int], n_visual: int):
        super().__init__()
        d = cfg.dim
        self.cfg = cfg
        self.visual_proj = nn.ModuleList(nn.Linear(v, d) for v in visual_dims)
        self.speed = nn.Linear(1, d)
        self.target = nn.Linear(2, d)
        self.queries = nn.Parameter(torch.randn(1, N_WAYPOINTS + N_PATH, d) * 0.02)
        n = n_visual + 3 + N_WAYPOINTS + N_PATH
        self.pos_embed = nn.Parameter(torch.randn(1, n, d) * 0.02)
        self.blocks = nn.ModuleList(Block(d, cfg.heads, cfg.mlp_ratio, causal=True) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, 2)

    def forward(self, visual: list[torch.Tensor], speed: torch.Tensor, target_points: torch.Tensor):
        """-> residuals (B, 30, 2) [m] and the query outputs (B, 30, dim)."""
        s, tp = conditioning(speed, target_points)
        b = s.shape[0]
        toks = [p(v) for p, v in zip(self.visual_proj, visual)]
        toks += [self.speed(s)[:, None], self.target(tp), self.queries.expand(b, -1, -1)]
        x = torch.cat(toks, 1) + self.pos_embed
        for blk in self.blocks:
            x = blk(x)
        q = self.norm(x[:, -(N_WAYPOINTS + N_PATH):])
        return self.head(q), q


class MaskHead(nn.Module):
    """Per-patch logit: log-sum-exp over the action queries of the scaled dot product between the
    patch token (key) and the query output."""

    def __init__(self, token_dim: int, action_dim: int):
        super().__init__()
        self.key = nn.Linear(token_dim, action_dim)
        self.query = nn.Linear(action_dim, action_dim)
        self.bias = nn.Parameter(torch.zeros(1))

    def forward(self, tokens: torch.Tensor, query_out: torch.Tensor) -> torch.Tensor:
        # tokens: (B, N, Dt), query_out: (B, Q, Da) -> logits (B, N)
        k, q = self.key(tokens), self.query(query_out)
        att = torch.einsum("bnd,bqd->bnq", k, q) / math.sqrt(k.shape[-1])
        return torch.logsumexp(att, -1) - math.log(q.shape[1]) + self.bias


# --- the whole model -------------------------------------------------------------------------------

class EtaModel(nn.Module):
    """Encoders + forecaster + action model + mask head, wired per ModelConfig.features.

    Training: `losses(batch, weights)`, through `encode_large`, `encode_small`, `forecast`, `decode`.
    The agents call the parts themselves (`large`, `small`, `forecaster`, `action`, each traced for
    inference), so that f_large can run off the critical path.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        e = cfg.encoder
        rows, cols = e.grid
        self.grid, self.pooled_grid = (rows, cols), (rows // 2, cols // 2)
        n_pool = self.pooled_grid[0] * self.pooled_grid[1]
        self.large = ViT(e) if cfg.uses_large else None
        self.small = ViT(e, depth=e.small_depth) if cfg.uses_small else None
        self.forecaster = Forecaster(e.dim, n_pool, cfg.forecast) if cfg.uses_forecast else None
        n_streams = 2 if cfg.features in ("async", "gt") else 1
        self.action = ActionModel(cfg.action, [e.dim] * n_streams, n_pool * n_streams)
        self.mask_head = MaskHead(e.dim, cfg.action.dim) if cfg.mask_on != "none" else None

    def init_encoders(self, large_state: dict) -> None:
        """Both encoders from ONE pre-trained large encoder; the small one is its first third."""
        ref = ViT(self.cfg.encoder)
        ref.load_state_dict(large_state)
        if self.large is not None:
            self.large.load_state_dict(ref.state_dict())
        if self.small is not None:
            self.small.load_state_dict(ref.truncated(self.cfg.encoder.small_depth).state_dict())

    # --- inference pieces ---
    def encode_large(self, images: torch.Tensor) -> torch.Tensor:
        """-> patch tokens (B, R*C, D) of f_large."""
        return self.large(images)

    def encode_small(self, images: torch.Tensor) -> torch.Tensor:
        return self.small(images)

    def pool(self, tokens: torch.Tensor) -> torch.Tensor:
        return pool2x2(tokens, self.grid)

    def forecast(self, large_past_pooled, action_past, speed_past, tp_past) -> torch.Tensor:
        return self.forecaster(large_past_pooled, action_past, speed_past, tp_past)

    def decode(self, visual: list[torch.Tensor], speed, target_points):
        """Pooled visual streams -> (residuals (B, 30, 2), query outputs)."""
        return self.action(visual, speed, target_points)

    # --- training ---
    def pool_any(self, tokens: torch.Tensor) -> torch.Tensor:
        """Pool patch tokens; tokens that are pooled already pass through."""
        return self.pool(tokens) if tokens.shape[1] == self.grid[0] * self.grid[1] else tokens

    def losses(self, batch: dict, forecast_weight: float = 0.5, mask_weight: float = 1 / 16,
               features: str | None = None, large_fn=None, small_fn=None,
               predictions: dict | None = None) -> dict[str, torch.Tensor]:
        """Weighted losses of one batch; "loss" is their sum. predictions, when given, receives the
        batch's predicted residuals (detached) under "residuals". `features` overrides the config's
        (the test-time swap of variant F). large_fn(images, batch, which) -> tokens replaces
        f_large (a frozen encoder's feature cache; which is "image" or "image_past"); it may
        return patch tokens or pooled ones. small_fn does the same for f_small (patch tokens)."""
        feats = features or self.cfg.features

        def large(which):
            img = batch.get(which)
            return self.encode_large(img) if large_fn is None else large_fn(img, batch, which)

        out: dict[str, torch.Tensor] = {}
        tokens = {}
        visual = []
        if feats in ("large", "gt"):
            tokens["large"] = large("image")
            visual.append(self.pool_any(tokens["large"]))
        if feats in ("async", "forecast"):
            past = self.pool_any(large("image_past"))
            # The action predicted at t - delta (batch["action_past"], given by the training loop)
            # or, without it, the expert's plan of t - delta.
            action_past = batch.get("action_past")
            if action_past is None:
                action_past = action_to_residuals(batch["waypoints_past"].float(), batch["path_past"].float())
            fc = self.forecast(past, action_past, batch["speed_past"], batch["target_points_past"])
            tokens["forecast"] = fc
            visual.append(fc)
            if forecast_weight > 0:
                with torch.no_grad():  # stop-gradient target: f_large(frame t)
                    target = self.pool_any(large("image"))
                out["forecast"] = forecast_weight * F.l1_loss(fc, target)
        if feats in ("small", "async", "gt"):
            tokens["small"] = (self.encode_small(batch["image"]) if small_fn is None
                               else small_fn(batch.get("image"), batch, "image"))
            visual.append(self.pool_any(tokens["small"]))
        res, q = self.decode(visual, batch["speed"], batch["target_points"])
        if predictions is not None:
            predictions["residuals"] = res.detach()
        target_res = action_to_residuals(batch["waypoints"].float(), batch["path"].float())
        out["waypoints"] = F.l1_loss(res[:, :N_WAYPOINTS], target_res[:, :N_WAYPOINTS])
        out["path"] = F.l1_loss(res[:, N_WAYPOINTS:], target_res[:, N_WAYPOINTS:])
        if self.mask_head is not None and mask_weight > 0 and self.cfg.mask_on in tokens:
            toks = tokens[self.cfg.mask_on]
            mask = batch["mask"].float()[:, None]  # (B, 1, R, C) on the camera's mask grid
            grid = self.grid if toks.shape[1] == self.grid[0] * self.grid[1] else self.pooled_grid
            if tuple(mask.shape[-2:]) != grid:  # coarser tokens: a cell is 1 where any point lands
                mask = F.adaptive_max_pool2d(mask, grid)
            logits = self.mask_head(toks, q)
            out["mask"] = mask_weight * F.binary_cross_entropy_with_logits(logits, mask.flatten(1))
        out["loss"] = sum(out.values())
        return out


class MlpModel(nn.Module):
    """The blind AD-MLP-style baseline: speed + target points + command -> the action residuals."""

    N_COMMANDS = 7

    def __init__(self, hidden: int = 256, depth: int = 3):
        super().__init__()
        layers, d = [], 1 + 4 + self.N_COMMANDS
        for _ in range(depth):
            layers += [nn.Linear(d, hidden), nn.GELU()]
            d = hidden
        layers.append(nn.Linear(d, 2 * (N_WAYPOINTS + N_PATH)))
        self.net = nn.Sequential(*layers)

    def forward(self, speed, target_points, command) -> torch.Tensor:
        s, tp = conditioning(speed, target_points)
        cmd = F.one_hot(command.long().reshape(-1).clamp(0, self.N_COMMANDS - 1), self.N_COMMANDS).float()
        return self.net(torch.cat([s, tp.flatten(1), cmd], 1)).view(-1, N_WAYPOINTS + N_PATH, 2)

    def losses(self, batch: dict, **_) -> dict[str, torch.Tensor]:
        res = self(batch["speed"], batch["target_points"], batch["command"])
        target_res = action_to_residuals(batch["waypoints"].float(), batch["path"].float())
        out = {"waypoints": F.l1_loss(res[:, :N_WAYPOINTS], target_res[:, :N_WAYPOINTS]),
               "path": F.l1_loss(res[:, N_WAYPOINTS:], target_res[:, N_WAYPOINTS:])}
        out["loss"] = out["waypoints"] + out["path"]
        return out


def traced(module: nn.Module, *example) -> nn.Module:
    """`module` as a TorchScript trace for inference: the same aten ops, without the Python that
    dispatches them (15-35 % off a batch-1 pass on a CPU). The trace is run on `example`
    a few times (the executor specialises on its first runs) and must give bit-identical outputs;
    where it does not, or where tracing fails, `module` itself is returned, so results never depend
    on this choice. (torch.compile would fuse kernels and change the floating-point results.)"""
    module.eval()
    with torch.inference_mode():
        want = module(*example)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)  # TorchScript is frozen, not removed, in torch 2.x
        try:
            fast = torch.jit.trace(module, example, check_trace=False)
        except Exception:  # an op the tracer cannot follow: stay eager
            return module
    with torch.inference_mode():
        for _ in range(3):
            if not _same(fast(*example), want):
                return module
    return fast


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    return isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)) and len(a) == len(b) and \
        all(_same(x, y) for x, y in zip(a, b))


def n_params(module: nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())
