"""One collected sample as a picture: camera frame, projected path and waypoints, action mask."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from eta_bench.data import buckets as bk
from eta_bench.data.collect import ego_to_world
from eta_bench.data.dataset import DemoDataset
from eta_bench.data.shards import atomic_write_bytes
from eta_bench.sim.camera import project

SCALE = 3
MASK_RGB = (40, 220, 90)
MASK_ALPHA = 0.35
PATH_RGB = (255, 40, 255)
WAYPOINT_RGB = (255, 220, 0)


def render_sample(ds: DemoDataset, index: int) -> np.ndarray:
    """(H*3 + caption, W*3, 3) uint8 RGB picture of sample `index`."""
    s = ds[index]
    cfg = ds.camera_config()
    row = ds.rows[index]
    d = ds.shard(row)
    pose = d["pose"][int(row["offset"])]
    img = s["image"].numpy().transpose(1, 2, 0)
    h, w = img.shape[:2]
    big = cv2.resize(img, (w * SCALE, h * SCALE), interpolation=cv2.INTER_NEAREST)
    # Mask patches, translucent, with their outlines.
    mask = s["mask"].numpy()
    patch = int(ds.info["patch"])
    over = big.copy()
    for r, c in zip(*np.nonzero(mask)):
        p0 = (int(c * patch * SCALE), int(r * patch * SCALE))
        p1 = (int((c + 1) * patch * SCALE) - 1, int((r + 1) * patch * SCALE) - 1)
        cv2.rectangle(over, p0, p1, MASK_RGB, -1)
    big = cv2.addWeighted(over, MASK_ALPHA, big, 1.0 - MASK_ALPHA, 0.0)
    for r, c in zip(*np.nonzero(mask)):
        p0 = (int(c * patch * SCALE), int(r * patch * SCALE))
        p1 = (int((c + 1) * patch * SCALE) - 1, int((r + 1) * patch * SCALE) - 1)
        cv2.rectangle(big, p0, p1, MASK_RGB, 1)
    # Path and waypoints with the camera model's projection.
    for pts, color, rad in ((s["path"].numpy(), PATH_RGB, 3), (s["waypoints"].numpy(), WAYPOINT_RGB, 5)):
        uv, depth = project(cfg, float(pose[0]), float(pose[1]), float(pose[2]), ego_to_world(pose, pts))
        prev = None
        for (u, v), z in zip(uv, depth):
            if not z > 0.5:
                prev = None
                continue
            q = (int(round(u * SCALE)), int(round(v * SCALE)))
            if prev is not None:
                cv2.line(big, prev, q, color, 1, cv2.LINE_AA)
            cv2.circle(big, q, rad, color, -1 if color == PATH_RGB else 2, cv2.LINE_AA)
            prev = q
    cap = np.zeros((44, big.shape[1], 3), np.uint8)
    names = bk.names(s["buckets"].numpy())
    line1 = (f"{row['route']} tick {s['tick']} (past {s['tick_past']})  v={float(s['speed']):.1f} m/s  "
             f"cmd {int(s['command'])}  magenta: path  yellow: waypoints  green: mask")
    cv2.putText(cap, line1, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(cap, "buckets: " + (", ".join(names) or "-"), (6, 36), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (200, 200, 200), 1, cv2.LINE_AA)
    return np.concatenate([big, cap], 0)


def show_sample(data_dir: str, index: int, out_png: str) -> str:
    """Write the picture of sample `index` of a collected folder to out_png (atomically)."""
    ds = DemoDataset(data_dir)
    if not -len(ds) <= index < len(ds):
        raise IndexError(f"sample {index} out of range: {data_dir} has {len(ds)} samples")
    pic = render_sample(ds, index % len(ds))
    ok, buf = cv2.imencode(".png", cv2.cvtColor(pic, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    atomic_write_bytes(Path(out_png), buf.tobytes())
    return out_png
