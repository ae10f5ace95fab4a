"""Training of the ETA variants (and the encoder pre-training they start from), top to bottom."""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
import random
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, WeightedRandomSampler

from eta_bench.agents.eta import (PRETRAINED, AgentConfig, CheckpointError, build_model, load_config,
                                  load_encoder_state, save_checkpoint, save_encoder)
from eta_bench.agents.models import N_PATH, N_WAYPOINTS, prior_residuals

LOSS_COLUMNS = ("step", "epoch", "lr", "loss", "waypoints", "path", "mask", "forecast", "seconds")


class TrainError(ValueError):
    """A training run that cannot start; the message says why and what to do."""


def train(agent_name: str, data_dir, epochs: int | None = None, device: str = "cpu",
          out_dir: str | Path = "agents", seed: int = 0, max_minutes: float | None = None,
          progress: bool = True, *, config: AgentConfig | None = None,
          encoder_init: str | Path | None = "auto", config_dir: str | Path | None = None) -> Path:
    """Train one variant (or, for agent_name "encoder", pre-train the shared large encoder) and
    return the checkpoint path: <out_dir>/<name>.pt (encoder: <out_dir>/encoder_pretrained.pt),
    with <stem>.config.json (the resolved config), <stem>.loss.csv and <stem>.loss.png beside it.

    data_dir: a collected demonstration folder, a list of them (trained on as one), or any
      Dataset of that sample format. Frames marked label_ok False (expert-dart) never train.
    epochs / max_minutes: override the config's (max_minutes 0: no cap).
    encoder_init: "auto" = <out_dir>/encoder_pretrained.pt (required), a path, or None (scratch).
    Same seed on the same CPU -> the same loss curve.
    """
    from tqdm import tqdm

    # --- config -------------------------------------------------------------------------------
    cfg = config or load_config(agent_name, config_dir)
    if cfg.checkpoint and cfg.checkpoint != cfg.name:
        raise TrainError(f"{cfg.name} has no checkpoint of its own: it tests the checkpoint of "
                         f"'{cfg.checkpoint}' (train that one)")
    tc = cfg.train
    epochs = int(epochs or tc.epochs)
    max_minutes = tc.max_minutes if max_minutes is None else max_minutes
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(tc, epochs=epochs, max_minutes=float(max_minutes)))
    out = Path(out_dir)
    ckpt_path = out / (PRETRAINED if cfg.kind == "encoder" else f"{cfg.name}.pt")
    stem = ckpt_path.with_suffix("")

    # --- seeding ------------------------------------------------------------------------------
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)

    # --- the ONE pre-trained large encoder both encoders start from ---------------------------
    model = build_model(cfg)
    enc_path = None
    if cfg.kind == "eta" and encoder_init is not None:
        enc_path = out / PRETRAINED if encoder_init == "auto" else Path(encoder_init)
        if not enc_path.is_file():
            raise TrainError(f"pre-trained encoder {enc_path} not found: run "
                             f"`eta-bench train --agent encoder` (pretrain_encoder) first")

    # --- data: the demonstrations, drawn by the bucket-weighted sampler -----------------------
    store = None
    if enc_path is not None and frozen_encoders(cfg, model) and is_folder(data_dir):
        # Frozen f_small and f_large: their tokens come from the feature store (computed once per
        # encoder and folder) and the samples carry no images.
        store = FeatureStores([FeatureStore.open_or_build(d, enc_path, cfg.model.encoder, tc.feature_phases,
                                                          progress) for d in folders(data_dir)])
    ds = open_dataset(data_dir, images=store is None and cfg.kind != "mlp",  # mlp is blind
                      image_period=tc.frame_period)  # (a folder's; a Dataset given as such is taken whole)
    weights = sample_weights(ds, tc.sampler, bucket_overrides(tc))
    if not weights.any():
        raise TrainError(f"{data_dir}: no frame may train (every label_ok is False)")
    if store is not None:
        weights = np.where(store.row_of >= 0, weights, 0.0)  # only the frames the store holds
    if tc.frame_period > 1 and is_folder(data_dir):
        weights = np.where(frame_offsets(ds) % tc.frame_period == 0, weights, 0.0)
    weights = torch.as_tensor(weights, dtype=torch.double)
    n_samples = tc.samples_per_epoch or len(ds)
    gen = torch.Generator()
    gen.manual_seed(seed)
    sampler = WeightedRandomSampler(weights, num_samples=n_samples, replacement=True, generator=gen)
    loader = DataLoader(ds, batch_size=tc.batch_size, sampler=sampler, num_workers=0, drop_last=True)
    drop_gen = torch.Generator()
    drop_gen.manual_seed(seed + 1)  # speed dropout's draws, apart from the sampler's
    if len(loader) == 0:
        raise TrainError(f"{n_samples} samples per epoch is less than one batch of {tc.batch_size}")

    # --- model ---------------------------------------------------------------------------------
    if enc_path is not None:
        model.init_encoders(load_encoder_state(enc_path, cfg.model.encoder))
    model.to(device).train()
    large_fn = small_fn = None
    if store is not None:
        for enc in (model.large, model.small):
            if enc is not None:
                enc.requires_grad_(False).eval()
        large_fn, small_fn = store.reader("large"), store.reader("small")
    else:
        if cfg.kind == "eta" and model.small is not None and not tc.finetune_small:
            model.small.requires_grad_(False).eval()
        if cfg.kind == "eta" and model.large is not None and not tc.finetune_large:
            model.large.requires_grad_(False).eval()  # frozen: its features are cached per frame
            large_fn = FrozenFeatures(model, keep_patches=cfg.model.mask_on == "large",
                                      max_bytes=int(tc.cache_gb * 1e9))

    # --- optimiser: AdamW, encoders at lr_encoder, heads at lr; warm-up + cosine (restarts) ---
    enc_ids = {id(p) for name in ("large", "small") if getattr(model, name, None) is not None
               for p in getattr(model, name).parameters()}
    trainable = [p for p in model.parameters() if p.requires_grad]
    groups = [{"params": [p for p in trainable if id(p) not in enc_ids], "lr": tc.lr}]
    if any(id(p) in enc_ids for p in trainable):
        groups.append({"params": [p for p in trainable if id(p) in enc_ids], "lr": tc.lr_encoder})
    opt = torch.optim.AdamW(groups, weight_decay=tc.weight_decay)
    steps_per_epoch = len(loader)
    cycle = (tc.cycle_epochs or epochs) * steps_per_epoch
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, tc.warmup_steps, cycle, tc.min_lr_ratio))

    # --- f_forecast's conditioning: the action predicted at t - delta -----------------------------
    past = PastActions(len(ds)) if model_uses_forecast(cfg, model) and tc.past_action == "predicted" else None

    # --- loop -----------------------------------------------------------------------------------
    rows: list[dict] = []
    t0 = time.perf_counter()
    deadline = t0 + 60.0 * max_minutes if max_minutes else math.inf
    stopped = False
    step = 0
    bar = tqdm(total=epochs * steps_per_epoch, desc=f"train {cfg.name}", disable=not progress, unit="step")
    for epoch in range(epochs):
        for batch in loader:
            if past is not None:
                batch["action_past"] = past.lookup(batch)
            if tc.speed_dropout > 0:
                drop = torch.rand(len(batch["speed"]), generator=drop_gen) < tc.speed_dropout
                batch["speed"] = torch.where(drop, torch.zeros_like(batch["speed"]), batch["speed"])
            batch = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}
            preds: dict = {}
            losses = model.losses(batch, forecast_weight=cfg.loss.forecast, mask_weight=cfg.loss.mask,
                                  large_fn=large_fn, small_fn=small_fn, predictions=preds)
            if past is not None:
                past.store(batch["index"], preds["residuals"])
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            torch.nn.utils.clip_grad_norm_(trainable, tc.grad_clip)
            opt.step()
            sched.step()
            step += 1
            row = {"step": step, "epoch": epoch, "lr": opt.param_groups[0]["lr"],
                   "seconds": time.perf_counter() - t0}
            row.update({k: float(losses[k].detach()) if k in losses else "" for k in LOSS_COLUMNS[3:8]})
            rows.append(row)
            bar.update(1)
            bar.set_postfix(loss=f"{row['loss']:.3f}", epoch=epoch)
            if time.perf_counter() > deadline:
                stopped = True
                break
        if stopped:
            break
    bar.close()

    # --- checkpoint, resolved config, loss curves -------------------------------------------------
    model.to("cpu").eval()
    extra = {"steps": step, "epochs_done": step / steps_per_epoch, "seed": seed, "device": device,
             "stopped_by_time_cap": stopped, "minutes": (time.perf_counter() - t0) / 60.0,
             "samples": len(ds), "samples_drawn_from": int((weights > 0).sum()),
             "large_cached_frames": len(large_fn.cache) if isinstance(large_fn, FrozenFeatures) else None,
             "feature_store": store.describe() if store is not None else None,
             "past_action": tc.past_action if model_uses_forecast(cfg, model) else None,
             "past_action_predicted_share": past.predicted_share() if past is not None else None}
    if cfg.kind == "encoder":
        save_encoder(ckpt_path, model.large, cfg.model.encoder, extra)
    else:
        # Compact when the encoders came from the encoder file beside the checkpoint: their
        # unchanged (frozen) tensors are stored as a reference to that file, trained ones in full.
        save_checkpoint(ckpt_path, model, cfg, extra, encoder=enc_path)
    with open(f"{stem}.config.json", "w") as f:
        json.dump({"config": cfg.to_dict(), "run": extra}, f, indent=1)
    write_loss_curves(rows, Path(f"{stem}.loss.csv"), Path(f"{stem}.loss.png"), title=cfg.name)
    return ckpt_path


def pretrain_encoder(data_dir, epochs: int | None = None, device: str = "cpu", out_dir: str | Path = "agents",
                     seed: int = 0, max_minutes: float | None = None, progress: bool = True,
                     config: AgentConfig | None = None) -> Path:
    """The large encoder + a light (1-layer) action head and mask head trained on the
    demonstrations (the role CLIP plays in the paper) -> <out_dir>/encoder_pretrained.pt."""
    return train("encoder", data_dir, epochs, device, out_dir, seed, max_minutes, progress,
                 config=config, encoder_init=None)


def model_uses_forecast(cfg: AgentConfig, model) -> bool:
    """Whether the variant has f_forecast (and so a conditioning on the action of t - delta)."""
    return cfg.kind == "eta" and getattr(model, "forecaster", None) is not None


class PastActions:
    """f_forecast's conditioning in training: the action the model itself predicted for the frame of
    t - delta, as the agent has it at test time (its own output of that tick), not the expert's plan.

    Every training step stores its (detached) predictions per sample index; a sample reads the
    latest prediction made for its t - delta frame, made by the weights of some steps ago, as a
    prediction of 0.5 s ago is at test time. A frame with no prediction yet gets the prior the
    agent uses on a route's first tick (straight ahead at the speed of t - delta).
    """

    def __init__(self, n: int):
        self.res = torch.zeros(n, N_WAYPOINTS + N_PATH, 2)
        self.have = torch.zeros(n, dtype=torch.bool)
        self.hits = self.lookups = 0

    def lookup(self, batch: dict) -> torch.Tensor:
        if "index" not in batch or "index_past" not in batch:
            raise TrainError("train.past_action = 'predicted' needs samples with 'index' and "
                             "'index_past' (the dataset indices of frame t and of t - delta)")
        idx = torch.as_tensor(batch["index_past"]).long()
        have = self.have[idx]
        out = prior_residuals(batch["speed_past"])
        out[have] = self.res[idx[have]]
        self.hits += int(have.sum())
        self.lookups += len(idx)
        return out

    def store(self, index, residuals: torch.Tensor) -> None:
        idx = torch.as_tensor(index).long().cpu()
        self.res[idx] = residuals.detach().float().cpu()
        self.have[idx] = True

    def predicted_share(self) -> float:
        """Share of the lookups that found a prediction (the rest got the prior)."""
        return self.hits / max(self.lookups, 1)


class FrozenFeatures:
    """f_large's features per frame (route, tick), computed once: a frozen encoder gives the same
    every epoch. Stored fp16 on the CPU (pooled, or all patch tokens when the mask reads them);
    the same rounded values are returned on first and later use, so runs stay reproducible."""

    def __init__(self, model, keep_patches: bool, max_bytes: int):
        self.model, self.keep_patches, self.max_bytes = model, keep_patches, max_bytes
        self.cache: dict[tuple, torch.Tensor] = {}
        self.bytes = 0

    def __call__(self, images: torch.Tensor, batch: dict, which: str) -> torch.Tensor:
        tick_key = "tick" if which == "image" else "tick_past"
        if "route" not in batch or tick_key not in batch:
            with torch.no_grad():
                return self._encode(images)
        keys = list(zip(batch["route"], torch.as_tensor(batch[tick_key]).tolist()))
        missing = {}
        for i, k in enumerate(keys):
            if k not in self.cache and k not in missing:
                missing[k] = i
        fresh = {}
        if missing:
            with torch.no_grad():
                feats = self._encode(images[list(missing.values())]).half().cpu()
            for k, f in zip(missing, feats):
                fresh[k] = f
                if self.bytes < self.max_bytes:
                    self.cache[k] = f
                    self.bytes += f.numel() * f.element_size()
        out = torch.stack([self.cache[k] if k in self.cache else fresh[k] for k in keys])
        return out.float().to(images.device)

    def _encode(self, images: torch.Tensor) -> torch.Tensor:
        t = self.model.encode_large(images)
        return t if self.keep_patches else self.model.pool(t)


def lr_factor(step: int, warmup: int, cycle: int, floor: float) -> float:
    """Linear warm-up over `warmup` steps, then cosine from 1 to `floor` restarting every `cycle`."""
    if step < warmup:
        return (step + 1) / warmup
    s = (step - warmup) % max(cycle - warmup, 1) if cycle > warmup else 0
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * s / max(cycle - warmup, 1)))


def folders(data_dir) -> list[Path]:
    """The demonstration folders of `data_dir` (one folder or a list of them)."""
    if isinstance(data_dir, Dataset) or data_dir is None:
        return []
    items = [data_dir] if isinstance(data_dir, (str, Path)) else list(data_dir)
    return [Path(d) for d in items]


def is_folder(data_dir) -> bool:
    """True when data_dir is one collected folder or a list of them (not a Dataset)."""
    paths = folders(data_dir)
    return bool(paths) and all(p.is_dir() for p in paths)


def open_dataset(data_dir, images: bool = True, image_period: int = 1) -> Dataset:
    if isinstance(data_dir, Dataset):
        return data_dir
    paths = folders(data_dir)
    for p in paths or [data_dir]:
        if p is None or not Path(p).is_dir():
            raise TrainError(f"no demonstration folder {p} (collect one with eta_bench.data.collect)")
    from eta_bench.data.dataset import DemoDataset, DemoFolders

    # Every shard stays in memory: without images a few hundred MB for the train suite; with them
    # the PNGs of every image_period-th frame (the train suite at 5: about 3.7 GB).
    parts = [DemoDataset(p, images=images, cache_shards=1_000_000, image_period=image_period) for p in paths]
    return parts[0] if len(parts) == 1 else DemoFolders(parts)


def frame_offsets(ds: Dataset) -> np.ndarray:
    """Each sample's frame offset within its route (a collected folder's rows)."""
    rows = getattr(ds, "rows", None)
    if rows is None:
        raise TrainError("train.frame_period > 1 needs a collected demonstration folder")
    return np.array([int(r["offset"]) for r in rows], dtype=np.int64)


def frozen_encoders(cfg: AgentConfig, model) -> bool:
    """True when no encoder of this variant trains (then their tokens can come from a store)."""
    tc = cfg.train
    return (model.large is None or not tc.finetune_large) and (model.small is None or not tc.finetune_small)


class FeatureStore:
    """The frozen pre-trained encoder's patch tokens of selected frames of a demonstration folder:
    f_small's (its first third) and f_large's, from one pass per frame, fp16, in a memory map that
    all training processes share through the page cache.

    Files: <data>/features/<encoder sha256[:12]>-p<phases>.f16 (Shape: (frames, 2, tokens, dim);
    [:, 0] small, [:, 1] large) and .json (the frames, the encoder and the data they belong to),
    written last, so a half-built store is never read. Frames kept: offset % past_frames < phases
    within each route, so the past frame (t - 0.5 s) of every kept frame is kept too.
    """

    def __init__(self, meta_path: Path, n_rows: int):
        self.meta_path = meta_path
        self.meta = json.loads(meta_path.read_text())
        shape = tuple(self.meta["shape"])
        self.data = np.memmap(meta_path.with_suffix(".f16"), dtype=np.float16, mode="r", shape=shape)
        self.row_of = np.full(n_rows, -1, dtype=np.int64)
        self.row_of[np.asarray(self.meta["indices"], dtype=np.int64)] = np.arange(shape[0])

    @staticmethod
    def select(ds, phases: int) -> np.ndarray:
        period = max(int(ds.past_frames), 1)
        return np.array([i for i, r in enumerate(ds.rows) if int(r["offset"]) % period < phases], dtype=np.int64)

    @staticmethod
    def data_digest(ds, indices: np.ndarray) -> str:
        h = hashlib.sha256()
        for i in indices:
            r = ds.rows[int(i)]
            h.update(f"{r['route']}:{r['offset']}:{r['crc32']};".encode())
        return h.hexdigest()

    @classmethod
    def open_or_build(cls, data_dir, enc_path: Path, enc_cfg, phases: int, progress: bool = True) -> "FeatureStore":
        from eta_bench.agents.eta import encoder_digest
        from eta_bench.agents.models import ViT
        from eta_bench.data.dataset import DemoDataset

        state = load_encoder_state(enc_path, enc_cfg)
        enc_sha = encoder_digest({k: v.half() for k, v in state.items()})
        ds = DemoDataset(data_dir)
        indices = cls.select(ds, phases)
        if not len(indices):
            raise TrainError(f"{data_dir}: no frames for the feature store (phases={phases})")
        digest = cls.data_digest(ds, indices)
        folder = Path(data_dir) / "features"
        meta_path = folder / f"{enc_sha[:12]}-p{phases}.json"
        if meta_path.is_file():
            meta = json.loads(meta_path.read_text())
            if meta.get("encoder_sha256") == enc_sha and meta.get("data_sha256") == digest:
                return cls(meta_path, len(ds))
        folder.mkdir(parents=True, exist_ok=True)
        vit = ViT(enc_cfg)
        vit.load_state_dict(state)
        vit.eval()
        n_tok = enc_cfg.grid[0] * enc_cfg.grid[1]
        shape = (len(indices), 2, n_tok, enc_cfg.dim)
        tmp = meta_path.with_name(f".{meta_path.stem}.{os.getpid()}.f16")
        mm = np.memmap(tmp, dtype=np.float16, mode="w+", shape=shape)
        from tqdm import tqdm

        batch = 32
        try:
            with torch.inference_mode():
                for s in tqdm(range(0, len(indices), batch), desc="feature store", disable=not progress, unit="batch"):
                    idx = indices[s:s + batch]
                    imgs = torch.stack([ds[int(i)]["image"] for i in idx])
                    small, large = vit.forward_prefix(imgs, enc_cfg.small_depth)
                    mm[s:s + len(idx), 0] = small.half().numpy()
                    mm[s:s + len(idx), 1] = large.half().numpy()
            mm.flush()
            del mm
            os.replace(tmp, meta_path.with_suffix(".f16"))
        finally:
            if tmp.exists():
                tmp.unlink()
        meta = {"encoder": str(enc_path), "encoder_sha256": enc_sha, "data": str(data_dir), "data_sha256": digest,
                "phases": phases, "past_frames": ds.past_frames, "shape": list(shape),
                "small_depth": enc_cfg.small_depth, "indices": indices.tolist()}
        tmp_meta = meta_path.with_name(f".{meta_path.name}.{os.getpid()}.tmp")
        tmp_meta.write_text(json.dumps(meta))
        os.replace(tmp_meta, meta_path)
        return cls(meta_path, len(ds))

    def reader(self, which: str):
        """-> fn(images, batch, image_key) -> float32 patch tokens (B, tokens, dim) of `which`."""
        j = {"small": 0, "large": 1}[which]

        def read(_images, batch: dict, image_key: str) -> torch.Tensor:
            idx = torch.as_tensor(batch["index" if image_key == "image" else "index_past"]).numpy()
            rows = self.row_of[idx]
            if (rows < 0).any():
                raise TrainError(f"sample {int(idx[rows < 0][0])} is not in the feature store {self.meta_path}")
            order = np.argsort(rows)
            got = np.empty((len(rows),) + self.data.shape[2:], dtype=np.float16)
            got[order] = self.data[rows[order], j]
            return torch.from_numpy(got).float()

        return read

    def describe(self) -> dict:
        return {"file": str(self.meta_path), "frames": int(self.data.shape[0]), "phases": self.meta["phases"]}


class FeatureStores:
    """The feature stores of several folders trained on as one (DemoFolders): a sample's global
    index goes to its folder's store."""

    def __init__(self, stores: list[FeatureStore]):
        self.stores = stores
        self.starts = np.concatenate([[0], np.cumsum([len(s.row_of) for s in stores])]).astype(np.int64)
        self.row_of = np.concatenate([s.row_of for s in stores])
        self.part_of = np.concatenate([np.full(len(s.row_of), j) for j, s in enumerate(stores)])

    def reader(self, which: str):
        reads = [s.reader(which) for s in self.stores]
        if len(reads) == 1:
            return reads[0]

        def read(images, batch: dict, image_key: str) -> torch.Tensor:
            key = "index" if image_key == "image" else "index_past"
            idx = torch.as_tensor(batch[key]).numpy()
            parts = self.part_of[idx]
            out = None
            for j in np.unique(parts):
                sel = np.flatnonzero(parts == j)
                got = reads[j](images, {key: idx[sel] - self.starts[j]}, image_key)
                if out is None:
                    out = torch.empty((len(idx),) + tuple(got.shape[1:]), dtype=got.dtype)
                out[torch.as_tensor(sel)] = got
            return out

        return read

    def describe(self) -> dict | list[dict]:
        d = [s.describe() for s in self.stores]
        return d[0] if len(d) == 1 else d


def bucket_overrides(tc) -> dict[str, float]:
    """The bucket weights a TrainConfig sets over eta_bench.data.buckets.WEIGHTS."""
    return {"accel_from_scratch": tc.scratch_weight, "hazard_front": tc.hazard_weight,
            "swerving": tc.hazard_weight}


def sample_weights(ds: Dataset, mode: str = "balanced", weights: dict[str, float] | None = None) -> np.ndarray:
    """Per-sample weights from the buckets (the data package's table of bucket weights), over
    the frames that may train (label_ok); the others weigh 0."""
    from eta_bench.data.buckets import frame_weights

    flags = getattr(ds, "bucket_flags", None)
    if flags is None:
        flags = np.stack([np.asarray(ds[i]["buckets"], dtype=bool) for i in range(len(ds))])
    ok = np.asarray(getattr(ds, "label_ok", np.ones(len(flags), bool)), dtype=bool)
    out = np.zeros(len(flags), dtype=float)
    if ok.any():
        out[ok] = frame_weights(flags[ok], mode, weights)
    return out


def write_loss_curves(rows: list[dict], csv_path: Path, png_path: Path, title: str = "") -> None:
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(LOSS_COLUMNS))
        w.writeheader()
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    steps = np.array([r["step"] for r in rows])
    for k in ("loss", "waypoints", "path", "mask", "forecast"):
        v = np.array([r[k] if r[k] != "" else np.nan for r in rows], dtype=float)
        if np.isfinite(v).any():
            ax.plot(steps, _smooth(v), label=k, lw=1.5 if k == "loss" else 1.0)
    ax.set_xlabel("step")
    ax.set_ylabel("loss (weighted)")
    ax.set_yscale("log")
    ax.set_title(f"{title}: training loss (moving average)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


def _smooth(v: np.ndarray, k: int = 20) -> np.ndarray:
    if len(v) < k:
        return v
    c = np.convolve(np.nan_to_num(v), np.ones(k) / k, mode="valid")
    return np.concatenate([np.full(k - 1, np.nan), c])


class SyntheticDemos(Dataset):
    """An in-memory dataset in the demonstration format (for tests and timing without data).

    A bright vertical bar's column encodes the road's curvature; the waypoints follow that curve
    at the sample's speed, so the task is learnable from the image and speed.
    """

    def __init__(self, n: int = 64, seed: int = 0, height: int = 128, width: int = 256):
        from eta_bench.data.buckets import BUCKETS

        g = np.random.default_rng(seed)
        self.n, self.h, self.w = n, height, width
        self.curv = g.uniform(-0.05, 0.05, n)  # [1/m]
        self.speed = g.uniform(0.0, 10.0, n)  # [m/s]
        self.bucket_flags = g.random((n, len(BUCKETS))) < 0.2
        self.seed = seed

    def __len__(self) -> int:
        return self.n

    def _image(self, curv: float) -> torch.Tensor:
        img = torch.full((3, self.h, self.w), 60, dtype=torch.uint8)
        c = int((curv + 0.05) / 0.1 * (self.w - 16))
        img[:, self.h // 2:, c:c + 16] = 230
        return img

    @staticmethod
    def _action(curv: float, speed: float) -> tuple[torch.Tensor, torch.Tensor]:
        s_wp = speed * 0.5 * np.arange(1, N_WAYPOINTS + 1)
        s_path = 2.5 + np.arange(N_PATH, dtype=float)

        def arc(s):
            return np.stack([s, 0.5 * curv * s ** 2], 1).astype(np.float32)

        return torch.from_numpy(arc(s_wp)), torch.from_numpy(arc(s_path))

    def __getitem__(self, i: int) -> dict:
        curv, v = float(self.curv[i]), float(self.speed[i])
        wp, path = self._action(curv, v)
        tp = torch.tensor([[20.0, 0.5 * curv * 400.0], [40.0, 0.5 * curv * 1600.0]])
        mask = torch.zeros(self.h // 16, self.w // 16)
        mask[4:, int((curv + 0.05) / 0.1 * (self.w // 16 - 1))] = 1.0
        return {"image": self._image(curv), "image_past": self._image(curv * 0.9),
                "speed": torch.tensor(v, dtype=torch.float32), "speed_past": torch.tensor(v, dtype=torch.float32),
                "target_points": tp, "target_points_past": tp.clone(),
                "command": torch.tensor(4), "command_past": torch.tensor(4),
                "waypoints": wp, "path": path, "waypoints_past": wp.clone(), "path_past": path.clone(),
                "mask": mask, "buckets": torch.from_numpy(self.bucket_flags[i].copy()),
                "route": f"synthetic_{i % 4}", "tick": 20 * i, "tick_past": 20 * i - 10, "index": i,
                "index_past": i}  # image_past is drawn from this sample itself


__all__ = ["train", "pretrain_encoder", "TrainError", "CheckpointError", "SyntheticDemos", "lr_factor"]
