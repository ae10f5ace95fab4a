"""The training view of a collected folder: a torch Dataset of (t - 0.5 s, t) samples, and the
bucket-weighted sampler."""
from __future__ import annotations

import zlib
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, WeightedRandomSampler

from eta_bench.data import buckets as bk
from eta_bench.data import shards as sh

BUCKET_NAMES = bk.BUCKETS  # order of the "buckets" vector of a sample

# Keys of a sample. Ego frame: x forward, y right [m]; "_past" = the same route 5 frames
# (0.5 s at 10 Hz) earlier, clamped to the route's first frame.
SAMPLE_KEYS = (
    "image",  # uint8 (3, H, W) RGB, frame t
    "image_past",  # uint8 (3, H, W), frame t - 0.5 s
    "speed", "speed_past",  # float32 () [m/s]
    "target_points", "target_points_past",  # float32 (2, 2)
    "command", "command_past",  # int64 () CARLA RoadOption
    "waypoints", "waypoints_past",  # float32 (10, 2), 0.5 s apart
    "path", "path_past",  # float32 (20, 2), 1 m apart from 2.5 m
    "mask",  # float32 (rows, cols) action mask of frame t
    "buckets",  # bool (len(BUCKET_NAMES),)
    "route",  # str
    "tick", "tick_past",  # int 20 Hz ticks of the two frames
    "index", "index_past",  # int, the indices of the samples of frame t and of frame t - 0.5 s
)


class DemoFolders(Dataset):
    """Several collected folders as one dataset (e.g. the expert's demonstrations and its DART
    recoveries): their rows in order, each sample's "index"/"index_past" offset by the rows of
    the folders before its own."""

    def __init__(self, parts: list["DemoDataset"]):
        if not parts:
            raise ValueError("DemoFolders needs at least one folder")
        pf = {p.past_frames for p in parts}
        if len(pf) > 1:
            raise ValueError(f"folders differ in past_frames ({sorted(pf)}): "
                             + ", ".join(str(p.folder) for p in parts))
        self.parts = list(parts)
        self.starts = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
        self.rows = [r for p in parts for r in p.rows]
        self.bucket_flags = np.concatenate([p.bucket_flags for p in parts])
        self.label_ok = np.concatenate([p.label_ok for p in parts])
        self.past_frames = parts[0].past_frames
        self.info = parts[0].info

    def __len__(self) -> int:
        return int(self.starts[-1])

    def camera_config(self):
        return self.parts[0].camera_config()

    def __getitem__(self, i: int) -> dict:
        if i < 0:
            i += len(self)
        j = int(np.searchsorted(self.starts, i, side="right") - 1)
        sample = self.parts[j][int(i - self.starts[j])]
        sample["index"] = int(sample["index"] + self.starts[j])
        sample["index_past"] = int(sample["index_past"] + self.starts[j])
        return sample


class DemoDataset(Dataset):
    """Samples of a collected folder, one per manifest frame, in manifest order.

    Shards are read whole, checked against the manifest's shard checksum, and kept in an LRU
    cache of `cache_shards` routes; frames are PNG-decoded on access and checked against their
    own checksum. A shard that fails raises sh.ShardError naming it.
    """

    def __init__(self, folder: str | Path, past_frames: int | None = None, cache_shards: int = 64,
                 verify_frames: bool = True, images: bool = True, image_period: int = 1):
        self.folder = Path(folder)
        self.info = sh.read_info(self.folder)
        if self.info.get("buckets") != list(BUCKET_NAMES):
            raise ValueError(f"{self.folder}: bucket names differ from this code's "
                             f"({self.info.get('buckets')} vs {list(BUCKET_NAMES)})")
        rows, _ = sh.read_manifest(self.folder)
        if not rows:
            raise ValueError(f"{self.folder}: no complete route in {sh.MANIFEST_FILE}")
        self.rows = rows
        self.past_frames = int(self.info.get("past_frames", 5) if past_frames is None else past_frames)
        self.cache_shards = max(1, int(cache_shards))
        self.verify_frames = verify_frames
        self.images = images  # False: samples without "image"/"image_past" (features come from a cache)
        # n > 1: a cached shard keeps the images of the frames at offset % n == 0 only (memory for
        # whole train suites); asking for another frame's image raises ShardError.
        self.image_period = max(1, int(image_period))
        self._cache: OrderedDict[str, dict] = OrderedDict()
        # Shape: (N, B)
        self.bucket_flags = np.stack([bk.from_bitmask(r["buckets"]) for r in rows])
        # Frames whose label is the driven future of a perturbed control (expert-dart) do not train.
        self.label_ok = np.array([bool(r.get("label_ok", True)) for r in rows], dtype=bool)
        self.routes = list(dict.fromkeys(r["route"] for r in rows))

    def __len__(self) -> int:
        return len(self.rows)

    def camera_config(self):
        from eta_bench.sim.camera import CameraConfig

        return CameraConfig(**self.info["camera"])

    def shard(self, row: dict) -> dict:
        key = row["shard"]
        d = self._cache.get(key)
        if d is None:
            d = sh.read_shard(self.folder / key, row["shard_crc32"])
            if not self.images:
                d.pop("png", None)
            elif self.image_period > 1:
                d = sh.keep_frames(d, self.image_period)
            self._cache[key] = d
            while len(self._cache) > self.cache_shards:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return d

    def _image(self, d: dict, row_k: int, crc: int | None, where: str) -> torch.Tensor:
        buf = sh.frame_bytes(d, row_k)
        if self.image_period > 1 and row_k % self.image_period:
            raise sh.ShardError(f"{where}: frame {row_k}'s image is not kept (image_period {self.image_period})")
        if crc is not None and zlib.crc32(buf.tobytes()) != int(crc):
            raise sh.ShardError(f"corrupt shard {where}: frame {row_k} checksum mismatch")
        img = sh.decode_frame(buf, where)
        return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))

    def __getitem__(self, i: int) -> dict:
        if i < 0:
            i += len(self)
        row = self.rows[i]
        d = self.shard(row)
        k = int(row["offset"])
        kp = max(k - self.past_frames, 0)  # same shard = same route, clamped to its first frame
        where = str(self.folder / row["shard"])
        past_crc = self.rows[i - (k - kp)]["crc32"] if self.verify_frames else None
        f32 = lambda a: torch.from_numpy(np.asarray(a, dtype=np.float32))  # noqa: E731
        sample = {
            "image": self._image(d, k, row["crc32"] if self.verify_frames else None, where),
            "image_past": self._image(d, kp, past_crc, where),
        } if self.images else {}
        return sample | {
            "speed": f32(d["speed"][k]), "speed_past": f32(d["speed"][kp]),
            "target_points": f32(d["target_points"][k]), "target_points_past": f32(d["target_points"][kp]),
            "command": torch.tensor(int(d["command"][k])), "command_past": torch.tensor(int(d["command"][kp])),
            "waypoints": f32(d["waypoints"][k]), "waypoints_past": f32(d["waypoints"][kp]),
            "path": f32(d["path"][k]), "path_past": f32(d["path"][kp]),
            "mask": f32(d["mask"][k]),
            "buckets": torch.from_numpy(d["buckets"][k].astype(bool)),
            "route": row["route"], "tick": int(d["tick"][k]), "tick_past": int(d["tick"][kp]),
            "index": i, "index_past": i - (k - kp),
        }


def bucket_weights(ds: DemoDataset, mode: str = "balanced", weights: dict[str, float] | None = None) -> np.ndarray:
    """Per-sample weights, see buckets.frame_weights."""
    return bk.frame_weights(ds.bucket_flags, mode, weights)


def bucket_sampler(ds: DemoDataset, num_samples: int | None = None, seed: int = 0,
                   mode: str = "balanced") -> WeightedRandomSampler:
    """A seeded WeightedRandomSampler (with replacement) over the dataset's bucket weights;
    num_samples defaults to len(ds) (one "epoch")."""
    w = torch.as_tensor(bucket_weights(ds, mode), dtype=torch.double)
    g = torch.Generator()
    g.manual_seed(int(seed))
    return WeightedRandomSampler(w, num_samples=int(num_samples or len(ds)), replacement=True, generator=g)


def bucket_counts(ds: DemoDataset) -> dict[str, int]:
    return {b: int(c) for b, c in zip(BUCKET_NAMES, ds.bucket_flags.sum(0))}
