"""The training dataset: (t - 0.5 s, t) pairs within a route, sample format, bucket sampler."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from eta_bench.data import buckets as bk
from eta_bench.data.collect import collect
from eta_bench.data.dataset import BUCKET_NAMES, DemoDataset, bucket_sampler, bucket_weights
from eta_bench.data.show import show_sample

ROUTES = ["0046", "0146"]


@pytest.fixture(scope="module")
def ds(tmp_path_factory) -> DemoDataset:
    out = tmp_path_factory.mktemp("demo") / "d"
    collect("smoke", str(out), agent="cruise", routes=ROUTES, progress=False)
    return DemoDataset(out)


def test_past_frame_never_crosses_routes(ds):
    assert ds.routes == ROUTES
    first_tick = {}
    for i in range(len(ds)):
        row = ds.rows[i]
        first_tick.setdefault(row["route"], row["tick"])
        s = ds[i]
        assert s["route"] == row["route"] and s["tick"] == row["tick"]
        # 5 frames = 10 ticks back, clamped to the route's own first frame.
        assert s["tick_past"] == max(s["tick"] - 10, first_tick[s["route"]])
        past = ds.rows[i - (s["tick"] - s["tick_past"]) // 2]
        assert past["route"] == s["route"] and past["tick"] == s["tick_past"]
    # Across the boundary: the second route's first frames pair with themselves.
    j = next(i for i, r in enumerate(ds.rows) if r["route"] == ROUTES[1])
    for i in range(j, j + 5):
        s = ds[i]
        assert s["tick_past"] == ds.rows[j]["tick"]
        assert torch.equal(s["image_past"], ds[j]["image"])


def test_sample_format(ds):
    s = ds[30]
    cfg = ds.camera_config()
    assert s["image"].dtype == torch.uint8 and s["image"].shape == (3, cfg.height, cfg.width)
    assert s["image_past"].shape == s["image"].shape
    shapes = {"target_points": (2, 2), "target_points_past": (2, 2), "waypoints": (10, 2),
              "waypoints_past": (10, 2), "path": (20, 2), "path_past": (20, 2), "mask": (8, 16),
              "speed": (), "speed_past": (), "command": (), "command_past": ()}
    for k, shp in shapes.items():
        assert tuple(s[k].shape) == shp, k
    assert s["mask"].dtype == torch.float32 and set(s["mask"].unique().tolist()) <= {0.0, 1.0}
    assert s["buckets"].dtype == torch.bool and len(s["buckets"]) == len(BUCKET_NAMES)
    assert not torch.equal(s["image"], s["image_past"])  # the car moved in 0.5 s
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch["image"].shape == (4, 3, cfg.height, cfg.width) and len(batch["route"]) == 4


def test_frame_weights_known_answer():
    f = np.zeros((4, len(bk.BUCKETS)), bool)
    L, R, A, B = (bk.BUCKET_INDEX[b] for b in ("steer_left", "steer_right", "accel_light", "braking"))
    f[0, L] = True  # steer_left alone: 3 / 1
    f[1, [A, B]] = True  # accel_light 2 / 2 + braking 1 / 1
    f[2, A] = True  # accel_light 2 / 2
    # frame 3 in no bucket: the "other" bucket, 1 / 1
    np.testing.assert_allclose(bk.frame_weights(f), [3.0, 2.0, 1.0, 1.0])
    np.testing.assert_allclose(bk.frame_weights(f, "max"), [3.0, 2.0, 2.0, 1.0])
    assert bk.WEIGHTS["steer_right"] == 3 and bk.WEIGHTS["accel_medium"] == 2
    assert bk.WEIGHTS["accel_strong"] == bk.WEIGHTS["pedestrian"] == 1
    assert np.array_equal(bk.from_bitmask(bk.bitmask(f[1])), f[1])


def test_bucket_weights_can_be_replaced_per_bucket():
    f = np.zeros((3, len(bk.BUCKETS)), bool)
    f[0, bk.BUCKET_INDEX["accel_from_scratch"]] = True
    f[1, bk.BUCKET_INDEX["steer_left"]] = True
    np.testing.assert_allclose(bk.frame_weights(f), [1.0, 3.0, 1.0])
    np.testing.assert_allclose(bk.frame_weights(f, weights={"accel_from_scratch": 3.0}), [3.0, 3.0, 1.0])
    np.testing.assert_allclose(bk.frame_weights(f, "max", {"steer_left": 0.5}), [1.0, 0.5, 1.0])
    with pytest.raises(ValueError, match="unknown bucket.*no_such"):
        bk.frame_weights(f, weights={"no_such": 1.0})


def test_image_period_keeps_every_nth_frames_image_only(ds):
    slim = DemoDataset(ds.folder, image_period=5)
    offsets = [int(r["offset"]) for r in ds.rows]
    kept = [i for i, k in enumerate(offsets) if k % 5 == 0]
    dropped = [i for i, k in enumerate(offsets) if k % 5]
    assert kept and dropped
    for i in kept[:12]:
        a, b = ds[i], slim[i]
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["image_past"], b["image_past"])
        assert torch.equal(a["waypoints"], b["waypoints"])
    with pytest.raises(Exception, match="not kept"):
        slim[dropped[0]]
    full = ds.shard(ds.rows[0])["png"].nbytes
    assert slim.shard(ds.rows[0])["png"].nbytes < 0.3 * full  # a fifth of the frames' bytes


def test_sampler_is_seeded_and_follows_the_weights(ds):
    a = list(bucket_sampler(ds, 500, seed=3))
    b = list(bucket_sampler(ds, 500, seed=3))
    c = list(bucket_sampler(ds, 500, seed=4))
    assert a == b and a != c
    # The weights are the known-answer frame weights of the frames' own buckets.
    w = bucket_weights(ds)
    np.testing.assert_array_equal(w, bk.frame_weights(ds.bucket_flags))
    levels = sorted(set(w.tolist()))
    assert len(levels) >= 2, "the test data needs frames of different weights"
    # Draw often: the share of draws landing on the frames of each weight level is that level's
    # share of the total weight (6 standard deviations of slack at 40000 draws), which a sampler
    # that ignores the weights (uniform) misses.
    n = 40_000
    draws = np.bincount(np.fromiter(bucket_sampler(ds, n, seed=0), int), minlength=len(ds))
    uniform_off = 0.0
    for v in levels:
        frames = w == v
        want = v * frames.sum() / w.sum()
        assert abs(draws[frames].sum() / n - want) < 6 * np.sqrt(want * (1 - want) / n) + 1e-3, v
        uniform_off = max(uniform_off, abs(frames.mean() - want))
    assert uniform_off > 0.02  # the weighted and the uniform shares are told apart


def test_show_sample_writes_a_picture(ds, tmp_path):
    import cv2

    out = tmp_path / "s.png"
    show_sample(str(ds.folder), 40, str(out))
    img = cv2.imread(str(out))
    cfg = ds.camera_config()
    assert img.shape[1] == cfg.width * 3 and img.shape[0] > cfg.height * 3
    with pytest.raises(IndexError):
        show_sample(str(ds.folder), len(ds), str(tmp_path / "x.png"))
