"""Open-loop probe of a base-like variant (f_large on frame t) on collected frames: how far its
waypoints and path are from the ones recorded, and whether it says "stop" where the recording
stood. A quick screen between checkpoints; open-loop figures do not predict closed-loop scores.

    python -m eta_bench.agents.eta.probe CHECKPOINT FOLDER [--every N] [--variant base]
"""
from __future__ import annotations

import argparse
import json

import numpy as np
import torch

STOP_STEP = 0.2  # [m] first waypoint step below this: standing (0.4 m/s)
WAYPOINTS = 4  # the first 4 waypoints (2 s)


def open_loop(checkpoint: str, folder: str, every: int = 3, variant: str = "base", batch: int = 64) -> dict:
    """Figures over every `every`-th frame of a collected folder (L1 in metres, x and y summed)."""
    from eta_bench.agents.eta.agent import make_agent
    from eta_bench.agents.models import residuals_to_action
    from eta_bench.data import buckets as bk
    from eta_bench.data.dataset import DemoDataset

    m = make_agent(variant, checkpoint=checkpoint).model.eval()
    if m.cfg.features != "large":
        raise ValueError(f"{variant}: the probe reads f_large of frame t only (features = 'large')")
    ds = DemoDataset(folder, cache_shards=8)
    idx = list(range(0, len(ds), max(1, int(every))))
    hz = bk.BUCKET_INDEX["hazard_front"]
    cols: dict[str, list] = {"wp": [], "path": [], "hazard": [], "stop_label": [], "stop_pred": []}
    with torch.inference_mode():
        for s0 in range(0, len(idx), batch):
            b = torch.utils.data.default_collate([ds[i] for i in idx[s0:s0 + batch]])
            res, _ = m.decode([m.pool(m.encode_large(b["image"]))], b["speed"], b["target_points"])
            wp, path = residuals_to_action(res)
            cols["wp"] += (wp[:, :WAYPOINTS] - b["waypoints"][:, :WAYPOINTS]).abs().sum(-1).mean(1).tolist()
            cols["path"] += (path - b["path"]).abs().sum(-1).mean(1).tolist()
            cols["hazard"] += b["buckets"][:, hz].tolist()
            cols["stop_label"] += ((b["waypoints"][:, 1] - b["waypoints"][:, 0]).norm(dim=-1) < STOP_STEP).tolist()
            cols["stop_pred"] += ((wp[:, 1] - wp[:, 0]).norm(dim=-1) < STOP_STEP).tolist()
    a = {k: np.asarray(v) for k, v in cols.items()}
    h, st = a["hazard"].astype(bool), a["stop_label"].astype(bool)

    def mean(x):
        return float(x.mean()) if len(x) else None

    return {"checkpoint": str(checkpoint), "folder": str(folder), "frames": len(idx),
            "waypoints_l1": mean(a["wp"]), "path_l1": mean(a["path"]),
            "hazard_front_frames": int(h.sum()), "hazard_front_waypoints_l1": mean(a["wp"][h]),
            "hazard_front_path_l1": mean(a["path"][h]),
            "stop_frames": int(st.sum()), "stop_predicted_share": mean(a["stop_pred"][st]),
            "false_stop_share": mean(a["stop_pred"][~st])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m eta_bench.agents.eta.probe", description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("folder", help="a collected demonstration folder (eta-bench collect)")
    p.add_argument("--every", type=int, default=3)
    p.add_argument("--variant", default="base")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print(json.dumps(open_loop(a.checkpoint, a.folder, a.every, a.variant), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
