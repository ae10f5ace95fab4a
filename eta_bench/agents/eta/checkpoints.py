"""Checkpoint IO of the ETA agents: save, load, the shared pre-trained encoder and the compact
format that refers to it."""
from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

import torch
from torch import nn

from eta_bench.agents.eta.config import AgentConfig, CheckpointError
from eta_bench.agents.models import EncoderConfig


PRETRAINED = "encoder_pretrained.pt"  # the one large encoder every variant starts from
CHECKPOINT_FORMAT = 2  # 2: compact (frozen encoder tensors by reference to encoder_pretrained.pt); 1: self-contained
CHECKPOINT_FORMAT_SELF_CONTAINED = 1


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
