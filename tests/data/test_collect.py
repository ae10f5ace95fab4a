"""Demonstration collection: action mask, waypoints, commit/resume after SIGKILL, checksums."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eta_bench.data import shards as sh
from eta_bench.data.collect import CollectError, action_mask, collect, future_waypoints
from eta_bench.data.dataset import DemoDataset
from eta_bench.record import DT
from eta_bench.sim.camera import CameraConfig
from eta_bench.sim.env import to_ego_frame

ROUTES = ["0046", "0146"]  # smoke: HardBreakRoute, PedestrianCrossing (short)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "d"
    s = collect("smoke", str(out), agent="cruise", routes=ROUTES, progress=False)
    assert s["routes"] == 2 and s["frames"] > 100
    return out


def _hand_pixel(cfg: CameraConfig, x: float, y: float) -> tuple[float, float]:
    """Ground point (x forward, y right) [m] in the ego frame to (u, v), worked out from the
    camera's definition: mounted mount_x ahead at mount_height, pitched down by pitch_deg."""
    p = math.radians(cfg.pitch_deg)
    dx, h = x - cfg.mount_x, cfg.mount_height
    depth = dx * math.cos(p) + h * math.sin(p)
    down = -dx * math.sin(p) + h * math.cos(p)
    f = (cfg.width / 2) / math.tan(math.radians(cfg.fov_deg) / 2)
    return cfg.width / 2 + f * y / depth, cfg.height / 2 + f * down / depth


def test_mask_of_a_straight_path_lands_on_the_centre_patches():
    cfg = CameraConfig()
    xs = np.arange(5.0, 25.5, 1.0)
    # Just left and right of the centre line: the two centre columns (7 and 8).
    path = np.stack([xs, np.full_like(xs, -0.2)], 1)
    wps = np.stack([xs, np.full_like(xs, 0.2)], 1)[::2]
    expected = np.zeros((8, 16), np.uint8)
    for x, y in np.concatenate([path, wps]):
        u, v = _hand_pixel(cfg, x, y)
        expected[int(v // 16), int(u // 16)] = 1
    pose = (37.0, -12.0, 0.7)  # anywhere: the mask lives in the ego's view
    mask = action_mask(cfg, pose, path, wps)
    np.testing.assert_array_equal(mask, expected)
    rows, cols = np.nonzero(mask)
    assert set(cols) == {7, 8}
    assert rows.min() >= int(cfg.horizon_v // 16) and rows.max() <= 7  # ground below the horizon
    assert mask[:3].sum() == 0  # nothing in the sky
    # 5 m ahead (3.5 m from the camera) is low in the image, 25 m near the horizon.
    assert _hand_pixel(cfg, 5.0, 0.0)[1] > 96 and _hand_pixel(cfg, 25.0, 0.0)[1] < 64


def test_points_behind_or_outside_the_image_leave_the_mask_empty():
    cfg = CameraConfig()
    pts = np.array([[-5.0, 0.0], [1.0, 0.0], [5.0, 40.0]])  # behind, under the camera, far aside
    assert action_mask(cfg, (0.0, 0.0, 0.0), pts, np.zeros((0, 2))).sum() == 0


def test_waypoints_of_a_straight_constant_speed_drive():
    v, yaw = 8.0, 0.3  # [m/s], [rad]
    t = np.arange(200) * DT
    poses = np.stack([5 + v * t * np.cos(yaw), -2 + v * t * np.sin(yaw), np.full_like(t, yaw)], 1)
    wp = future_waypoints(poses, 20)
    np.testing.assert_allclose(wp, np.stack([v * 0.5 * np.arange(1, 11), np.zeros(10)], 1), atol=1e-9)
    # Near the end the last pose is held: 150 + 10k > 199 from k = 5 on.
    wp = future_waypoints(poses, 150)
    last = v * (199 - 150) * DT
    np.testing.assert_allclose(wp[:, 0], np.minimum(v * 0.5 * np.arange(1, 11), last), atol=1e-9)


def test_collected_waypoints_match_the_logged_poses(data_dir):
    d = sh.read_shard(data_dir / "shards" / f"{ROUTES[0]}.npz")
    p20 = d["poses20"]
    for k in range(0, len(d["tick"]), 7):
        t = int(d["tick"][k])
        np.testing.assert_allclose(d["pose"][k], p20[t])
        idx = np.minimum(t + 10 * np.arange(1, 11), len(p20) - 1)
        np.testing.assert_allclose(d["waypoints"][k], to_ego_frame(p20[t], p20[idx, :2]), atol=1e-4)
    # cruise drives along its (straight) lane: waypoints ahead, near y = 0, spaced by speed.
    k = len(d["tick"]) // 3
    assert np.all(np.diff(d["waypoints"][k][:, 0]) >= -1e-4)
    assert np.abs(d["waypoints"][k][:, 1]).max() < 0.5
    assert d["mask"].shape[1:] == (8, 16) and d["mask"][k].sum() > 0
    assert d["path"].shape[1:] == (20, 2)


def test_manifest_and_info(data_dir):
    info = sh.read_info(data_dir)
    assert info["camera"] == CameraConfig().to_dict() and info["mask_grid"] == [8, 16]
    from eta_bench.sim import weather as wx

    assert [p["name"] for p in info["weather_presets"]] == list(wx.NAMES)
    meta = sh.read_shard(data_dir / sh.SHARD_DIR / f"{ROUTES[0]}.npz")["meta"]
    assert meta["weather_preset"] == wx.NAMES[meta["route"]["weather"]]
    rows, bad = sh.read_manifest(data_dir)
    assert not bad and {r["route"] for r in rows} == set(ROUTES)
    assert len({(r["route"], r["tick"]) for r in rows}) == len(rows)
    assert all(r["tick"] % 2 == 0 for r in rows)


def test_existing_folder_needs_resume_and_the_same_setup(data_dir):
    with pytest.raises(CollectError, match="--resume"):
        collect("smoke", str(data_dir), agent="cruise", routes=ROUTES, progress=False)
    with pytest.raises(CollectError, match="'agent' differs"):
        collect("smoke", str(data_dir), agent="expert", routes=ROUTES, resume=True, progress=False)
    s = collect("smoke", str(data_dir), agent="cruise", routes=ROUTES, resume=True, progress=False)
    assert s["skipped"] == 2 and s["frames"] == 0


_CHILD = """
import sys
from eta_bench.data.collect import collect
collect("smoke", sys.argv[1], agent="cruise", routes=sys.argv[2].split(","), progress=False)
"""


def test_sigkill_mid_collection_resumes_without_duplicates(tmp_path):
    out = tmp_path / "k"
    # Routes cruise finishes in seconds (it is blocked on 0046 after 70 simulated s), the
    # shortest first: it commits well within the deadline below.
    routes = ["0146", "0196", "0086"]
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(out), ",".join(routes)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    man = out / sh.MANIFEST_FILE
    deadline = time.monotonic() + 240  # a loaded machine: the kill waits for the first commit
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if man.exists() and man.stat().st_size > 0:
                break
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    rows, _ = sh.read_manifest(out)
    done_before = {r["route"] for r in rows}
    assert 1 <= len(done_before) < len(routes)
    # Simulate a kill mid-append as well: a torn line and an incomplete route block.
    with open(man, "a") as f:
        f.write(json.dumps({**rows[0], "route": routes[-1], "offset": 0, "n": 3}) + "\n")
        f.write('{"route": "%s", "tick": 4, "sha' % routes[1])
    s = collect("smoke", str(out), agent="cruise", routes=routes, resume=True, progress=False)
    assert s["skipped"] == len(done_before)
    rows, bad = sh.read_manifest(out)
    assert not bad
    keys = [(r["route"], r["tick"]) for r in rows]
    assert len(keys) == len(set(keys))
    for rid in routes:
        rr = [r for r in rows if r["route"] == rid]
        assert rr and [r["offset"] for r in rr] == list(range(rr[0]["n"]))
    assert not list((out / "shards").glob("*.tmp"))
    ds = DemoDataset(out)
    for i in range(0, len(ds), 25):  # every committed shard checks out
        ds[i]


def test_corrupt_shard_is_detected_by_checksum(data_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(data_dir, bad)
    shard = bad / "shards" / f"{ROUTES[1]}.npz"
    b = bytearray(shard.read_bytes())
    for k in range(len(b) // 2, len(b) // 2 + 8):
        b[k] ^= 0xFF
    shard.write_bytes(bytes(b))
    ds = DemoDataset(bad)
    i = next(i for i, r in enumerate(ds.rows) if r["route"] == ROUTES[1])
    ds[0]  # the other route is fine
    with pytest.raises(sh.ShardError, match=rf"corrupt shard .*{ROUTES[1]}\.npz.*checksum") as e:
        ds[i]
    assert "\n" not in str(e.value)
    # Without the checksum, damage still reads as a one-line error naming the file.
    with pytest.raises(sh.ShardError, match=rf"{ROUTES[1]}\.npz"):
        sh.read_shard(shard)
    shard.write_bytes(b[:100])
    with pytest.raises(sh.ShardError, match=rf"corrupt shard .*{ROUTES[1]}\.npz"):
        sh.read_shard(shard)


COUNTING_AGENT = str(Path(__file__).resolve().parents[1] / "resume_agent.py")


def _resets(path) -> list[str]:
    return [line.split()[0] for line in Path(path).read_text().splitlines()] if Path(path).exists() else []


def _collect_cli(out, routes, counts, *extra, hold=None):
    env = {**os.environ, "ETA_TEST_RESETS": str(counts)}
    if hold is not None:
        env["ETA_TEST_HOLD"] = str(hold)
    cmd = [sys.executable, "-m", "eta_bench.cli", "collect", "--agent", COUNTING_AGENT, "--suite", "smoke",
           "--routes", ",".join(routes), "--out", str(out), "--quiet", *extra]
    return cmd, env


@pytest.mark.slow
def test_sigkill_then_resume_collects_only_the_unfinished_routes(tmp_path):
    routes = ["0046", "0146", "0196"]
    cmd, env = _collect_cli(tmp_path / "ref", routes, tmp_path / "ref.txt")
    assert subprocess.run(cmd, env=env, capture_output=True).returncode == 0
    clean, _ = sh.read_manifest(tmp_path / "ref")

    out, counts = tmp_path / "k", tmp_path / "killed.txt"
    # One route, then the agent stops at the next reset: one route committed, two to go.
    cmd, env = _collect_cli(out, routes, counts, hold=1)
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    try:
        while len(_resets(counts)) < 2:
            assert proc.poll() is None and time.monotonic() < deadline, "no second reset"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    rows, bad = sh.read_manifest(out)
    assert not bad and {r["route"] for r in rows} == {routes[0]}  # the partial collection

    cmd, env = _collect_cli(out, routes, tmp_path / "resumed.txt", "--resume")
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert sorted(_resets(tmp_path / "resumed.txt")) == sorted(routes[1:])  # the first not again
    merged, bad = sh.read_manifest(out)
    assert not bad and merged == clean  # every frame's checksum, in suite order
    assert not list((out / "shards").glob("*.tmp"))
