"""On-disk format of a demonstration set: one shard per route, a JSON-lines manifest, checksums.

Layout of a collected folder:

    dataset.json        what was collected: format version, suite, agent, camera config, weather presets, patch
                        size, bucket names (the bit order of the manifest's bucket masks),
                        thresholds; written once, checked on --resume
    manifest.jsonl      one line per frame (10 Hz), see MANIFEST_KEYS
    shards/<route>.npz  one per route, np.savez_compressed arrays, see SHARD_ARRAYS

Frames are PNG (lossless, OpenCV, compression level 3: about 2 KB and 1 ms per 256x128 frame,
smaller than JPEG at quality 95 on these flat-shaded renders) concatenated in one uint8 array with
offsets. Every write is temp file + os.replace. A route is committed in two steps, shard first,
then its manifest lines in one append; a route counts as collected only when all its `n` lines are
in the manifest, so an interrupted collection has no half route (a shard without lines is
rewritten on resume; a truncated last line is dropped).

Checksums: `crc32` of each frame's PNG bytes and `shard_crc32` of the whole shard file, both in
the manifest; a mismatch or an unreadable shard raises ShardError naming the file.
"""
from __future__ import annotations

import io
import json
import os
import zlib
from pathlib import Path

import cv2
import numpy as np

FORMAT_VERSION = 1
PNG_LEVEL = 3
INFO_FILE = "dataset.json"
MANIFEST_FILE = "manifest.jsonl"
SHARD_DIR = "shards"

MANIFEST_KEYS = (
    "route",  # route id
    "tick",  # 20 Hz simulation tick of the frame
    "shard",  # shard path relative to the dataset folder
    "offset",  # frame index within the shard (= within the route, 10 Hz)
    "n",  # frames of the route (all lines of a route carry it)
    "buckets",  # int bit mask, bit i = dataset.json "buckets"[i]
    "crc32",  # of the frame's PNG bytes
    "shard_crc32",  # of the shard file
)
# Written by collections whose agent perturbs its own controls (expert-dart): False where the
# frame's label (its driven future) holds a perturbed tick or a contact, so it must not train.
OPTIONAL_MANIFEST_KEYS = ("label_ok",)

# Arrays of a shard (N frames at 10 Hz, T + 1 poses at 20 Hz). Ego frame: x forward, y right [m].
SHARD_ARRAYS = {
    "png": "uint8 (bytes,) concatenated PNG frames (RGB images stored as standard BGR PNGs)",
    "png_offsets": "int64 (N + 1,) frame k is png[png_offsets[k]:png_offsets[k + 1]]",
    "tick": "int32 (N,) 20 Hz tick",
    "speed": "float32 (N,) [m/s]",
    "acceleration": "float32 (N,) [m/s2] longitudinal, centred 0.5 s difference of the speed",
    "steering": "float32 (N,) [rad] front-wheel angle applied (positive right)",
    "target_points": "float32 (N, 2, 2) ego frame [m]",
    "command": "int8 (N,) CARLA RoadOption",
    "path": "float32 (N, 20, 2) planned path, ego frame [m]",
    "waypoints": "float32 (N, 10, 2) future positions 0.5 s apart, ego frame [m]",
    "mask": "uint8 (N, rows, cols) action mask on the patch grid",
    "buckets": "bool (N, B)",
    "pose": "float64 (N, 3) ego x, y [m], yaw [rad], world frame",
    "poses20": "float64 (T + 1, 3) every 20 Hz pose, the last after the final tick",
    "speed_target": "float32 (N,) [m/s] the expert's (NaN for other agents)",
    "actors": "float32 (M, 8) id, kind code, x, y, yaw, length, width, speed of actors within 50 m",
    "actors_offsets": "int64 (N + 1,) frame k's actors are actors[off[k]:off[k + 1]]",
    "lights": "int8 (N, n_lights) 0 green, 1 yellow, 2 red",
    "label_ok": "bool (N,) the frame may train (perturbing agents only; see OPTIONAL_MANIFEST_KEYS)",
    "meta": "uint8 JSON: route spec, agent, termination, kinds, light lines, per-frame plan extras",
}
LIGHT_CODES = {"green": 0, "yellow": 1, "red": 2}


class ShardError(RuntimeError):
    """A shard that is missing, unreadable or fails its checksum; the message names the file."""


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def encode_frame(img_rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img_rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def decode_frame(buf: np.ndarray | bytes, where: str = "") -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ShardError(f"corrupt shard {where}: a frame does not decode")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def write_shard(path: Path, arrays: dict, meta: dict) -> int:
    """Write a shard atomically; returns the crc32 of the file's bytes."""
    bio = io.BytesIO()
    np.savez_compressed(bio, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    data = bio.getvalue()
    atomic_write_bytes(path, data)
    return zlib.crc32(data)


def read_shard(path: Path, crc: int | None = None) -> dict:
    """All arrays of a shard (and "meta" as a dict), the file checked against crc first."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ShardError(f"unreadable shard {path}: {exc.strerror or exc}") from None
    if crc is not None and zlib.crc32(data) != int(crc):
        raise ShardError(f"corrupt shard {path}: checksum mismatch (crc32 {zlib.crc32(data):08x}, "
                         f"manifest {int(crc):08x})")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
        out["meta"] = json.loads(out["meta"].tobytes().decode())
    except Exception as exc:  # any damage: zip, zlib, npy header or JSON
        raise ShardError(f"corrupt shard {path}: unreadable ({type(exc).__name__}: {exc})"
                         .replace("\n", " ")) from None
    return out


def keep_frames(shard: dict, period: int) -> dict:
    """The shard with the PNG bytes of the frames at k % period == 0 only; the others' bytes are
    empty (frame_bytes gives b"" and decode_frame raises for them)."""
    off = shard["png_offsets"].astype(np.int64)
    keep = np.arange(len(off) - 1) % period == 0
    lengths = np.where(keep, np.diff(off), 0)
    parts = [shard["png"][int(off[k]):int(off[k + 1])] for k in np.flatnonzero(keep)]
    out = dict(shard)
    out["png"] = np.concatenate(parts) if parts else shard["png"][:0]
    out["png_offsets"] = np.concatenate([[0], np.cumsum(lengths)]).astype(shard["png_offsets"].dtype)
    return out


def frame_bytes(shard: dict, k: int) -> np.ndarray:
    off = shard["png_offsets"]
    return shard["png"][int(off[k]):int(off[k + 1])]


# --- manifest -----------------------------------------------------------------------------------

def read_manifest(folder: Path) -> tuple[list[dict], list[str]]:
    """(rows of complete routes, ids of incomplete routes). A route is complete when its lines
    carry offsets 0..n-1 exactly once; a torn last line is ignored."""
    path = Path(folder) / MANIFEST_FILE
    if not path.exists():
        return [], []
    by_route: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        lines = f.read().split(b"\n")
    for ln in lines:
        if not ln.strip():
            continue
        try:
            row = json.loads(ln)
        except json.JSONDecodeError:
            continue  # a line torn by a kill mid-append
        if not isinstance(row, dict) or not all(k in row for k in MANIFEST_KEYS):
            continue
        by_route.setdefault(row["route"], []).append(row)
    rows, bad = [], []
    for rid, rr in by_route.items():
        n = rr[0]["n"]
        offs = sorted(r["offset"] for r in rr)
        if offs == list(range(n)) and all(r["n"] == n for r in rr):
            rows += sorted(rr, key=lambda r: r["offset"])
        else:
            bad.append(rid)
    return rows, bad


def append_manifest(folder: Path, rows: list[dict]) -> None:
    """Append one route's lines in a single write, synced."""
    data = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in rows).encode()
    fd = os.open(Path(folder) / MANIFEST_FILE, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        # A torn previous line (kill mid-append) must not swallow this block's first line.
        if os.fstat(fd).st_size > 0:
            with open(Path(folder) / MANIFEST_FILE, "rb") as f:
                f.seek(-1, os.SEEK_END)
                if f.read(1) != b"\n":
                    data = b"\n" + data
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def write_manifest(folder: Path, rows: list[dict]) -> None:
    """Replace the manifest atomically (compaction on resume, suite order at the end)."""
    data = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in rows).encode()
    atomic_write_bytes(Path(folder) / MANIFEST_FILE, data)


def read_info(folder: Path) -> dict:
    path = Path(folder) / INFO_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{folder} is not a collected dataset (no {INFO_FILE})")
    return json.loads(path.read_text())
