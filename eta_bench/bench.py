"""Speed benchmarks that print figures (targets are checked by reading them, not in tests)."""
from __future__ import annotations

import os
import time

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

TYPICAL = "SequentialLaneChange"  # an urban three-lane road with traffic in two lanes


def _typical_env(route_type: str):
    from eta_bench.scenarios.gym import make_type_env

    env = make_type_env(route_type, seed=3)
    env.reset(seed=3)
    # Both sides of the comparison simulate the same vehicles (the background traffic placed at
    # the start included): no flow spawns new ones.
    env.world.flows.clear()
    return env


def _stock_road(env):
    """The same scene in stock highway-env: IDMVehicle traffic, a plain Vehicle as ego."""
    from highway_env.road.road import Road
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.kinematics import Vehicle

    w = env.world
    road = Road(network=w.layout.network, np_random=np.random.RandomState(3),
                road_objects=list(w.road.objects), neighbour_vehicles_connected_lanes=True)
    ego = Vehicle(road, w.ego.position.copy(), w.ego.heading, w.ego.speed)
    ego.act({"acceleration": 1.0, "steering": 0.0})
    road.vehicles = [ego] + [IDMVehicle.create_from(v) for v in w.road.vehicles if v is not w.ego]
    return road


def bench_sim(ticks: int = 400, route_type: str = TYPICAL) -> dict:
    """Harness ticks/s with the camera on vs highway-env's raw ticks/s on the same scene, the
    camera's ms per frame (with the scenery, in the route's weather and in every preset) vs
    highway-env's own render at the same size.
    Each figure is the best of three repeats, measured side by side in this one process."""
    from highway_env.envs.common.abstract import AbstractEnv

    from eta_bench.agents.cruise import CruiseAgent
    from eta_bench.record import DT

    agent = CruiseAgent()

    counts = []

    def harness(physics: bool = True) -> float:
        env = _typical_env(route_type)
        if not physics:  # the ego a ghost: what the solid bodies cost
            env.physics.before = lambda: None
            env.physics.resolve = lambda: []
        t0 = time.perf_counter()
        n = 0
        while n < ticks:
            obs = env.observation(("camera",), privileged=True)
            env.tick(agent.act(obs))
            counts.append(len(env.road.vehicles))
            n += 1
        return n / (time.perf_counter() - t0)

    def raw() -> float:
        road = _stock_road(_typical_env(route_type))
        t0 = time.perf_counter()
        for _ in range(ticks):
            road.act()
            road.step(DT)
        return ticks / (time.perf_counter() - t0)

    from eta_bench.sim import weather as wx

    cam_env = _typical_env(route_type)
    for _ in range(40):
        cam_env.tick([0.3, 0.0])

    def camera_ms(preset, clock=time.perf_counter) -> float:
        """The frame of tick 40 (street, scenery and traffic in view) rendered again and again."""
        env = cam_env
        scene = env.world.scene()
        e = env.world.ego
        ego_box = len(scene.boxes) - 1  # the ego's own box, which the camera sits in
        args = (float(e.position[0]), float(e.position[1]), float(e.heading))
        env.camera.render(scene, *args, ego_box_id=ego_box, weather=preset)  # the preset's tables
        t0 = clock()
        for _ in range(ticks):
            env.camera.render(scene, *args, ego_box_id=ego_box, weather=preset)
        return 1000.0 * (clock() - t0) / ticks

    def highway_render_ms(clock=time.perf_counter) -> float:
        env = _typical_env(route_type)
        for _ in range(40):
            env.tick([0.3, 0.0])
        cam = env.camera.cfg
        env.config.update(screen_width=cam.width, screen_height=cam.height, offscreen_rendering=True)
        env.render_mode = "rgb_array"
        AbstractEnv.render(env)  # creates highway-env's viewer
        n = max(ticks // 4, 25)
        t0 = clock()
        for _ in range(n):
            img = AbstractEnv.render(env)
        ms = 1000.0 * (clock() - t0) / n
        env.close()
        assert img is not None and img.shape[:2] == (cam.height, cam.width)
        return ms

    # Harness with and without physics taken in turns, so that a change in the machine's
    # load falls on both alike.
    runs = [(harness(True), harness(False)) for _ in range(3)]
    h = max(a for a, _ in runs)
    g = max(b for _, b in runs)
    r = max(raw() for _ in range(3))
    route_preset = cam_env.weather
    c = min(camera_ms(route_preset) for _ in range(3))
    hr = min(highway_render_ms() for _ in range(3))
    # CPU time of this process too: on a shared machine wall time also counts other jobs' turns.
    c_cpu = min(camera_ms(route_preset, time.process_time) for _ in range(3))
    hr_cpu = min(highway_render_ms(time.process_time) for _ in range(3))
    by_preset = {p.name: round(min(camera_ms(p) for _ in range(2)), 3) for p in wx.PRESETS}
    worst = max(by_preset, key=by_preset.get)
    env = _typical_env(route_type)
    return {
        "route_type": route_type,
        "vehicles": len(env.road.vehicles),  # at the start, ego and background traffic included
        "vehicles_mean": round(float(np.mean(counts)), 1),  # over the harness's ticks
        "background_vehicles": sum(getattr(v, "role", None) is not None for v in env.road.vehicles),
        "objects": len(env.road.objects),
        "ticks": ticks,
        "harness_ticks_per_s": round(h, 1),
        "raw_ticks_per_s": round(r, 1),
        "harness_vs_raw": round(h / r, 3),
        "harness_without_physics_ticks_per_s": round(g, 1),
        "physics_vs_without": round(h / g, 3),
        "camera_ms": round(c, 3),
        "highway_env_render_ms": round(hr, 3),
        "camera_speedup_vs_highway_env_render": round(hr / c, 2),
        "camera_cpu_ms": round(c_cpu, 3),
        "highway_env_render_cpu_ms": round(hr_cpu, 3),
        "camera_cpu_speedup_vs_highway_env_render": round(hr_cpu / c_cpu, 2),
        "camera_weather": route_preset.name,
        "camera_ms_by_weather": by_preset,
        "camera_speedup_worst_weather": [worst, round(hr / by_preset[worst], 2)],
        "camera_size": [env.camera.cfg.width, env.camera.cfg.height],
        "scenery_solids": int(len(cam_env.world.scene().scenery.rows)),
        "note": "best of 3 repeats each, one process, one core; raw = stock highway-env "
                "vehicles (IDMVehicle, Vehicle) on the same road and actors, no camera, no events",
        "numpy": np.__version__,
    }


def bench_runs(agents=("async", "base", "mlp"), suite: str = "mini", workers: int = 2,
               batch: int = 4, routes: int | None = None, out: str | os.PathLike | None = None) -> list[dict]:
    """Wall time of `eta-bench run` per agent, unbatched and with --batch `batch`, side by side
    in one sitting on this machine; the throughput ratio; whether the records are the same.

    routes: the suite's first N routes only (None: all). out: where the runs go (a temporary
    folder, removed afterwards, when None)."""
    import shutil
    import tempfile
    from pathlib import Path

    from eta_bench.results import driving_differences, load_results
    from eta_bench.runner import RunConfig, run
    from eta_bench.scenarios.suites import load_suite

    ids = tuple(r.route_id for r in load_suite(suite).routes)
    ids = ids[:routes] if routes else None
    root = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="eta_bench_runs_"))
    rows = []
    try:
        for agent in agents:
            wall = {}
            for b in (1, batch):
                d = root / f"{agent}_b{b}"
                t0 = time.perf_counter()
                run(RunConfig(agent=agent, suite=suite, routes=ids, out=str(d), workers=workers,
                              batch=b, progress=False))
                wall[b] = time.perf_counter() - t0
            n, differ = driving_differences(load_results(root / f"{agent}_b{batch}"),
                                            load_results(root / f"{agent}_b1"))
            rows.append({"agent": agent, "suite": suite, "routes": n, "workers": workers,
                         "batch": batch, "wall_s_unbatched": wall[1], "wall_s_batched": wall[batch],
                         "throughput_ratio": wall[1] / wall[batch], "routes_driven_differently": len(differ),
                         "load_average_1min": os.getloadavg()[0]})
    finally:
        if out is None:
            shutil.rmtree(root, ignore_errors=True)
    return rows
