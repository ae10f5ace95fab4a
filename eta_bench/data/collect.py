"""Demonstration collection: drive an agent (the expert) over a suite and store 10 Hz frames.

Per frame (every 2nd 20 Hz tick): the front camera frame, speed, target points, command, the
agent's planned path (the expert's plan_record(); other agents: the route), future waypoints
from the logged poses, the action mask, the data buckets and privileged state. See shards.py
for the format and buckets.py for the bucket definitions.
"""
from __future__ import annotations

import dataclasses

import json
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from eta_bench import pool
from eta_bench.data import buckets as bk
from eta_bench.data import shards as sh
from eta_bench.record import DT
from eta_bench.sim import weather as wx
from eta_bench.sim.camera import CameraConfig, patch_grid, points_to_patch_mask
from eta_bench.sim.world import RouteSpec

FRAME_STRIDE = 2  # 20 Hz ticks per stored frame (10 Hz)
N_WAYPOINTS = 10
WAYPOINT_DT = 0.5  # [s]
N_PATH = 20
PATH_FIRST = 2.5  # [m] first path point ahead of the ego centre
PATH_SPACING = 1.0  # [m]
PATCH = 16  # [px] patch of the action mask (ViT patch)
ACTOR_RANGE = 50.0  # [m] actors stored as privileged state
PAST_FRAMES = 5  # frames (10 Hz) back to t - 0.5 s, used by the dataset
ROUTE_TIMEOUT = 900.0  # [s] wall clock per route in a worker before it counts as hung


class CollectError(ValueError):
    """Bad input to a collection; the message names the culprit."""


# --- geometry ------------------------------------------------------------------------------------

def ego_to_world(pose, pts: np.ndarray) -> np.ndarray:
    """Ego-frame points (N, 2) (x forward, y right) to the world; inverse of env.to_ego_frame."""
    x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = np.cos(yaw), np.sin(yaw)
    p = np.asarray(pts, dtype=float).reshape(-1, 2)
    return np.stack([x + p[:, 0] * c - p[:, 1] * s, y + p[:, 0] * s + p[:, 1] * c], 1)


def action_mask(cfg: CameraConfig, pose, path_ego: np.ndarray, waypoints_ego: np.ndarray,
                patch: int = PATCH) -> np.ndarray:
    """(rows, cols) uint8: 1 in each patch that a path point or a waypoint projects into, with
    the camera model's own points_to_patch_mask (ground points, z = 0)."""
    pts = np.concatenate([np.asarray(path_ego, float).reshape(-1, 2),
                          np.asarray(waypoints_ego, float).reshape(-1, 2)])
    return points_to_patch_mask(cfg, tuple(map(float, pose)), ego_to_world(pose, pts), patch)


def future_waypoints(poses20: np.ndarray, tick: int, n: int = N_WAYPOINTS,
                     dt: float = WAYPOINT_DT) -> np.ndarray:
    """Positions at tick + k dt (k = 1..n) from 20 Hz poses (T + 1, 3), in the ego frame of the
    pose at `tick`; past the last pose (route ended) the last pose is held. Shape: (n, 2)."""
    from eta_bench.sim.env import to_ego_frame

    step = int(round(dt / DT))
    idx = np.minimum(tick + step * np.arange(1, n + 1), len(poses20) - 1)
    return to_ego_frame(poses20[tick], poses20[idx, :2])


def route_path(route, pose, progress: float) -> np.ndarray:
    """The fallback planned path: route points from PATH_FIRST ahead, 1 m apart, ego frame."""
    from eta_bench.sim.env import to_ego_frame

    s = progress + PATH_FIRST + PATH_SPACING * np.arange(N_PATH)
    pts = np.stack([np.interp(s, route.s, route.points[:, 0]), np.interp(s, route.s, route.points[:, 1])], 1)
    return to_ego_frame(pose, pts)


# --- one route -----------------------------------------------------------------------------------

def _plan(agent) -> dict:
    fn = getattr(agent, "plan_record", None)
    if not callable(fn):
        return {}
    try:
        rec = fn() or {}
    except Exception:
        return {}
    return rec if isinstance(rec, dict) else {}


def _actor_rows(world, ego_xy: np.ndarray, kinds: list[str]) -> np.ndarray:
    from eta_bench.sim import actors as ac

    rows = []
    for a in world.actors():
        p = np.asarray(a.position, dtype=float)
        if np.hypot(*(p - ego_xy)) > ACTOR_RANGE:
            continue
        kind = ac.actor_kind(a)
        if kind not in kinds:
            kinds.append(kind)
        rows.append((getattr(a, "actor_id", -1), kinds.index(kind), p[0], p[1], float(a.heading),
                     float(a.LENGTH), float(a.WIDTH), float(getattr(a, "speed", 0.0))))
    return np.array(rows, dtype=np.float32).reshape(-1, 8)


def drive_route(agent, route: RouteSpec, camera: CameraConfig | None = None,
                seed_index: int = 0) -> tuple[dict, dict]:
    """Drive one route as runner.run_route does (no latency, no video) and record it.
    Returns (shard arrays, meta). A crash mid-route keeps the frames before it (meta says why)."""
    from eta_bench.runner import _check_control, _one_line, env_seed
    from eta_bench.scenarios.gym import make_env

    cam = camera or CameraConfig()
    env = make_env(route, camera_config=cam)
    env.reset(seed=env_seed(route, seed_index))
    if callable(getattr(agent, "reset", None)):
        agent.reset(route)
    sensors = tuple(getattr(agent, "sensors", ()))
    privileged = bool(getattr(agent, "privileged", False))
    w = env.world
    kinds: list[str] = []
    f: dict[str, list] = {k: [] for k in ("png", "tick", "speed", "target_points", "command", "path",
                                          "pose", "progress", "speed_target", "actors", "lights",
                                          "plan", "world_b")}
    poses20, speeds20 = [], []
    perturbs = hasattr(agent, "perturbed")  # expert-dart: which ticks' controls were not its own
    perturbed20: list[bool] = []
    contact_tick = None
    term, detail = None, ""
    try:
        while env.termination is None:
            obs = env.observation(sensors, privileged)
            poses20.append(obs.pose.copy())
            speeds20.append(obs.speed)
            try:
                ctrl = _check_control(agent.act(obs))
            except Exception as exc:
                term, detail = "agent_crashed", _one_line(exc)
                break
            perturbed20.append(bool(getattr(agent, "perturbed", False)))
            if obs.tick % FRAME_STRIDE == 0:
                img = obs.images.get("camera")
                f["png"].append(sh.encode_frame(img if img is not None else env.render_camera()))
                rec = _plan(agent)
                path = np.asarray(rec.get("path", ()), dtype=float)
                if path.shape != (N_PATH, 2) or not np.all(np.isfinite(path)):
                    path = route_path(w.route, obs.pose, obs.progress)
                f["tick"].append(obs.tick)
                f["speed"].append(obs.speed)
                f["target_points"].append(np.asarray(obs.target_points, float))
                f["command"].append(obs.command)
                f["path"].append(path)
                f["pose"].append(obs.pose.copy())
                f["progress"].append(obs.progress)
                f["speed_target"].append(float(rec.get("speed_target", np.nan)))
                f["actors"].append(_actor_rows(w, obs.pose[:2], kinds))
                f["lights"].append([sh.LIGHT_CODES.get(tl.state(w.time), 0) for tl in w.lights])
                f["plan"].append({"cause": rec.get("speed_cause"), "hazards": rec.get("hazards", {})})
                f["world_b"].append(bk.world_buckets(w, route.type, obs.pose, obs.progress,
                                                     _ego_world(obs.pose, path)))
            env.tick(ctrl)
            if contact_tick is None and env.physics.contacts:
                contact_tick = obs.tick
    except Exception as exc:
        term, detail = "simulation_crashed", _one_line(exc)
    e = w.ego
    poses20.append(np.array([e.position[0], e.position[1], e.heading]))
    speeds20.append(float(e.speed))
    log = env.episode_log(getattr(agent, "name", "agent"))
    steer20 = np.asarray(log.trace["steering"], dtype=float)
    arrays, meta = _assemble(f, np.array(poses20), np.array(speeds20), steer20, cam, kinds, route, log,
                             term or log.termination.value, detail)
    if perturbs:
        arrays["label_ok"] = label_ok(arrays["tick"], np.array(perturbed20, bool), contact_tick)
        meta["perturbed_ticks"] = int(np.sum(perturbed20))
        meta["bursts"] = bursts(np.array(perturbed20, bool))
        meta["contact_tick"] = contact_tick
    return arrays, meta


def bursts(perturbed20: np.ndarray) -> list[list[int]]:
    """[first, last] tick of each run of perturbed ticks."""
    p = np.concatenate([[False], np.asarray(perturbed20, bool), [False]])
    edges = np.flatnonzero(np.diff(p.astype(np.int8)))
    return [[int(a), int(b) - 1] for a, b in zip(edges[::2], edges[1::2])]


def label_ok(ticks: np.ndarray, perturbed20: np.ndarray, contact_tick: int | None,
             clean_s: float | None = None) -> np.ndarray:
    """(N,) bool per frame: no perturbed 20 Hz tick in [t, t + clean_s] and t + clean_s before
    the first contact (a perturbation that ended in a contact teaches nothing after it)."""
    from eta_bench.agents.expert.dart import LABEL_CLEAN_S

    span = int(round((LABEL_CLEAN_S if clean_s is None else clean_s) / DT))
    bad = np.concatenate([[0], np.cumsum(np.asarray(perturbed20, dtype=np.int64))])
    t = np.asarray(ticks, dtype=np.int64)
    hi = np.minimum(t + span + 1, len(perturbed20))
    ok = bad[hi] - bad[np.minimum(t, len(perturbed20))] == 0
    if contact_tick is not None:
        ok &= t + span < contact_tick
    return ok


def _ego_world(pose, path_ego):
    return ego_to_world(pose, path_ego)


def _assemble(f, poses20, speeds20, steer20, cam, kinds, route, log, term, detail):
    n = len(f["tick"])
    ticks = np.array(f["tick"], dtype=np.int64)
    acc20 = bk.longitudinal_acc(speeds20, DT)
    wps = np.stack([future_waypoints(poses20, int(t)) for t in ticks]) if n else np.zeros((0, N_WAYPOINTS, 2))
    paths = np.array(f["path"], dtype=float).reshape(n, N_PATH, 2)
    rows, cols = patch_grid(cam, PATCH)
    masks = np.stack([action_mask(cam, f["pose"][k], paths[k], wps[k]) for k in range(n)]) if n \
        else np.zeros((0, rows, cols), np.uint8)
    steer = np.array([steer20[t] if t < len(steer20) else 0.0 for t in ticks])
    flags = np.zeros((n, len(bk.BUCKETS)), dtype=bool)
    for k, t in enumerate(ticks):
        d = bk.motion_buckets(float(f["speed"][k]), float(acc20[t]), float(steer[k]))
        d.update(f["world_b"][k])
        flags[k] = [d[b] for b in bk.BUCKETS]
    png_off = np.concatenate([[0], np.cumsum([len(b) for b in f["png"]])]).astype(np.int64)
    act_off = np.concatenate([[0], np.cumsum([len(a) for a in f["actors"]])]).astype(np.int64)
    n_lights = len(f["lights"][0]) if n else 0
    arrays = {
        "png": np.frombuffer(b"".join(f["png"]), np.uint8),
        "png_offsets": png_off,
        "tick": ticks.astype(np.int32),
        "speed": np.array(f["speed"], np.float32),
        "acceleration": acc20[ticks].astype(np.float32) if n else np.zeros(0, np.float32),
        "steering": steer.astype(np.float32),
        "target_points": np.array(f["target_points"], np.float32).reshape(n, 2, 2),
        "command": np.array(f["command"], np.int8),
        "path": paths.astype(np.float32),
        "waypoints": wps.astype(np.float32),
        "mask": masks.astype(np.uint8),
        "buckets": flags,
        "pose": np.array(f["pose"], np.float64).reshape(n, 3),
        "poses20": poses20.astype(np.float64),
        "speed_target": np.array(f["speed_target"], np.float32),
        "actors": np.concatenate(f["actors"]) if n else np.zeros((0, 8), np.float32),
        "actors_offsets": act_off,
        "lights": np.array(f["lights"], np.int8).reshape(n, n_lights),
    }
    meta = {"route": route.to_dict(), "weather_preset": wx.NAMES[route.weather], "agent": log.agent, "termination": term, "detail": detail,
            "route_length": log.route_length, "ticks": int(len(poses20) - 1), "frames": n,
            "actor_kinds": kinds, "plan": f["plan"], "progress": [float(p) for p in f["progress"]]}
    return arrays, meta


def collect_route(agent, route: RouteSpec, out: Path, camera: CameraConfig) -> tuple[list[dict], dict]:
    """Drive a route and write its shard; returns its manifest rows (not yet committed) and a
    summary. Frame checksums are of the PNG bytes, the shard's of the whole file."""
    t0 = time.perf_counter()
    arrays, meta = drive_route(agent, route, camera)
    rel = f"{sh.SHARD_DIR}/{route.route_id}.npz"
    crc = sh.write_shard(Path(out) / rel, arrays, meta)
    n = meta["frames"]
    off = arrays["png_offsets"]
    rows = [{"route": route.route_id, "tick": int(arrays["tick"][k]), "shard": rel, "offset": k,
             "n": n, "buckets": bk.bitmask(arrays["buckets"][k]),
             "crc32": zlib.crc32(arrays["png"][off[k]:off[k + 1]].tobytes()), "shard_crc32": crc}
            for k in range(n)]
    if "label_ok" in arrays:
        for r, ok in zip(rows, arrays["label_ok"]):
            r["label_ok"] = bool(ok)
    info = {"route": route.route_id, "frames": n, "termination": meta["termination"],
            "detail": meta["detail"], "wall_s": time.perf_counter() - t0}
    return rows, info


# --- workers -------------------------------------------------------------------------------------

def _worker_main(conn, agent_spec: str, out: str, cam_d: dict, parent: int) -> None:
    pool.worker_setup()  # an orphan must never write a shard behind a resumed collection's back
    from eta_bench.agents.base import load_agent
    from eta_bench.runner import _one_line

    agent = load_agent(agent_spec)
    cam = CameraConfig(**cam_d)
    while True:
        msg = conn.recv()
        if msg is None:
            break
        route = RouteSpec(**msg)
        try:
            if os.getppid() != parent:
                return
            res = collect_route(agent, route, Path(out), cam)
        except Exception as exc:
            res = ([], _failed(route, _one_line(exc)))
        conn.send(res)


def _iter_workers(routes: list[RouteSpec], agent: str, out: Path, cam: CameraConfig, workers: int):
    """Yield (route, rows, info) as worker processes finish routes (one route per task); a dead
    or hung worker's route is reported failed (nothing committed) and the worker replaced."""
    ctx = pool.context()

    def start() -> pool.Slot:
        return pool.start_worker(ctx, _worker_main, (agent, str(out), cam.to_dict(), os.getpid()))

    jobs = [(route, route.to_dict()) for route in routes]
    for route, reply, why in pool.iter_pool(jobs, start, workers, ROUTE_TIMEOUT):
        rows, info = reply if why is None else ([], _failed(route, why))
        yield route, rows, info


def _failed(route: RouteSpec, why: str) -> dict:
    return {"route": route.route_id, "frames": 0, "termination": "collect_failed", "detail": why,
            "wall_s": 0.0}


def _iter_inline(routes: list[RouteSpec], agent_spec: str, out: Path, cam: CameraConfig):
    from eta_bench.agents.base import load_agent
    from eta_bench.runner import _one_line

    agent = load_agent(agent_spec)
    for route in routes:
        try:
            rows, info = collect_route(agent, route, out, cam)
        except Exception as exc:
            rows, info = [], _failed(route, _one_line(exc))
        yield route, rows, info


# --- the collection ------------------------------------------------------------------------------

def dataset_info(suite, agent_spec: str, agent_name: str, cam: CameraConfig) -> dict:
    rows, cols = patch_grid(cam, PATCH)
    return {
        "format": sh.FORMAT_VERSION, "suite": suite.name, "suite_path": suite.path,
        "agent": agent_spec, "agent_name": agent_name, "camera": cam.to_dict(),
        "weather_presets": [dataclasses.asdict(p) for p in wx.PRESETS],  # route weather indexes these
        "patch": PATCH, "mask_grid": [rows, cols], "hz": 20 // FRAME_STRIDE, "frame_stride": FRAME_STRIDE,
        "past_frames": PAST_FRAMES,
        "waypoints": {"n": N_WAYPOINTS, "dt_s": WAYPOINT_DT},
        "path": {"n": N_PATH, "first_m": PATH_FIRST, "spacing_m": PATH_SPACING},
        "image": {"encoding": "png", "png_level": sh.PNG_LEVEL, "channels": "RGB"},
        "buckets": list(bk.BUCKETS), "bucket_weights": bk.WEIGHTS,
        "bucket_thresholds": {k: getattr(bk, k) for k in (
            "ACC_WINDOW", "SCRATCH_SPEED", "ACC_LIGHT", "ACC_MEDIUM", "ACC_STRONG", "BRAKE_ACC",
            "COAST_MIN_SPEED", "STEER_ANGLE", "LANE_HALF", "SIDE_LATERAL", "SIDE_MARGIN",
            "FRONT_RANGE", "REAR_RANGE", "STOP_RANGE", "LIGHT_RANGE", "PED_RANGE", "PED_LATERAL",
            "SHIFT_MIN")},
        "swerve_types": sorted(bk.SWERVE_TYPES),
        "manifest_keys": list(sh.MANIFEST_KEYS), "shard_arrays": sh.SHARD_ARRAYS,
        "light_codes": sh.LIGHT_CODES,
    }


_RESUME_KEYS = ("format", "suite", "agent", "camera", "weather_presets", "patch", "frame_stride", "buckets")


def collect(suite: str, out: str, workers: int = 1, resume: bool = False, agent: str = "expert",
            routes: list[str] | None = None, progress: bool = True,
            camera: CameraConfig | None = None) -> dict:
    """Collect demonstrations of `agent` on `suite` into the folder `out`.

    workers: 1 drives in this process; more use that many worker processes, one route per task.
    resume: continue a collection in `out`, skipping routes already complete.
    Returns {"frames", "routes", "skipped", "failed", "wall_s", "frames_per_s_per_worker",
    "total_frames", "out"} (frames and routes: collected by this call).
    """
    from eta_bench.agents.base import load_agent
    from eta_bench.scenarios.suites import load_suite

    if workers < 1:
        raise CollectError(f"--workers must be >= 1, got {workers}")
    st = load_suite(suite)
    if routes:
        st = st.select(list(routes))
    cam = camera or CameraConfig()
    probe = load_agent(agent)
    info = dataset_info(st, agent, probe.name, cam)
    if callable(getattr(probe, "close", None)):
        probe.close()
    outp = Path(out)
    info_path = outp / sh.INFO_FILE
    if info_path.exists():
        if not resume:
            raise CollectError(f"{info_path} exists: pass --resume to continue that collection, "
                               "or choose another --out")
        old = sh.read_info(outp)
        for k in _RESUME_KEYS:
            if old.get(k) != info.get(k):
                raise CollectError(f"{info_path}: cannot resume, '{k}' differs "
                                   f"({old.get(k)!r} there, {info.get(k)!r} now)")
    else:
        sh.atomic_write_bytes(info_path, (json.dumps(info, indent=2) + "\n").encode())
    (outp / sh.SHARD_DIR).mkdir(parents=True, exist_ok=True)
    rows, bad = sh.read_manifest(outp)
    if bad or (outp / sh.MANIFEST_FILE).exists():
        sh.write_manifest(outp, rows)  # drop torn lines and incomplete routes before appending
    done = {r["route"] for r in rows}
    todo = [r for r in st.routes if r.route_id not in done]
    skipped = len(st.routes) - len(todo)
    it = _iter_inline(todo, agent, outp, cam) if workers == 1 else \
        _iter_workers(todo, agent, outp, cam, workers)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(st.routes), initial=skipped, unit="route", dynamic_ncols=True, file=sys.stderr)
    t0 = time.perf_counter()
    frames, n_routes, failed = 0, 0, []
    for route, rr, rinfo in it:
        if rr:
            sh.append_manifest(outp, rr)  # the commit point of the route
            frames += len(rr)
            n_routes += 1
        else:
            failed.append(rinfo)
        if bar is not None:
            bar.set_postfix_str(f"{frames} frames")
            bar.update(1)
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    # Suite order, atomically.
    rows, _ = sh.read_manifest(outp)
    order = {r.route_id: i for i, r in enumerate(load_suite(suite).routes)}
    rows.sort(key=lambda r: (order.get(r["route"], 1 << 30), r["offset"]))
    sh.write_manifest(outp, rows)
    return {"out": str(outp), "frames": frames, "routes": n_routes, "skipped": skipped,
            "failed": failed, "wall_s": wall, "workers": workers,
            "frames_per_s_per_worker": frames / max(wall, 1e-9) / workers,
            "total_frames": len(rows)}
