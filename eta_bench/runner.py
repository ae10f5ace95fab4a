"""The closed-loop runner: routes x seeds through an agent, isolated, resumable, in parallel."""
from __future__ import annotations

import collections
import gzip
import json
import math
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from eta_bench import pool
from eta_bench.record import DT, EpisodeLog, Termination, empty_trace
from eta_bench.sim.world import RouteSpec

SEED_STRIDE = 7919  # env seed of repetition k: route.seed + k * SEED_STRIDE
WARMUP_TICKS = 10  # ticks left out of latency figures


class RunError(ValueError):
    """Bad input to a run; the message names the culprit."""


@dataclass(frozen=True)
class RunConfig:
    """One benchmark run. Saved, resolved, beside its results."""

    agent: str  # built-in name or path of an agent file
    suite: str  # suite name or path of a suite file
    out: str  # output folder
    routes: tuple[str, ...] | None = None  # a subset of route ids
    seeds: int = 1  # repetitions of each route, with different env seeds
    workers: int = 1  # parallel processes
    resume: bool = False
    video: bool = False
    backend: str = "local"  # local | ray
    route_timeout: float = 600.0  # [s] wall clock per route before the agent counts as hung
    latency: str = "off"  # off | measured | <milliseconds>
    comfort_mode: str = "b2d"  # b2d | physical, for the results' own comfort numbers
    progress: bool = True
    # Routes each worker drives in lockstep, one agent call per tick for all; None: the agent's
    # default (agents.base.default_batch), 1 with --latency measured.
    batch: int | None = None

    def __post_init__(self):
        if self.seeds < 1:
            raise RunError(f"--seeds must be >= 1, got {self.seeds}")
        if self.workers < 1:
            raise RunError(f"--workers must be >= 1, got {self.workers}")
        if self.backend not in ("local", "ray"):
            raise RunError(f"--backend must be local or ray, got {self.backend!r}")
        if self.comfort_mode not in ("b2d", "physical"):
            raise RunError(f"comfort mode must be b2d or physical, got {self.comfort_mode!r}")
        parse_latency(self.latency)
        if self.batch is None:
            from eta_bench.agents.base import default_batch
            object.__setattr__(self, "batch",  # a frozen dataclass: set once, here
                               1 if self.latency == "measured" else default_batch(self.agent))
        if self.batch < 1:
            raise RunError(f"--batch must be >= 1, got {self.batch}")
        if self.batch > 1 and self.latency == "measured":
            raise RunError("--latency measured needs --batch 1: a batched call serves several "
                           "routes, its time is no agent's latency")


def parse_latency(spec: str) -> float | str | None:
    """'off' -> None, 'measured' -> 'measured', '50' -> 50.0 [ms]."""
    if spec in (None, "off"):
        return None
    if spec == "measured":
        return "measured"
    try:
        ms = float(spec)
    except ValueError:
        raise RunError(f"--latency must be off, measured or milliseconds, got {spec!r}") from None
    if not (0.0 <= ms < 10_000.0):
        raise RunError(f"--latency {spec}: milliseconds must be in [0, 10000)")
    return ms


def env_seed(route: RouteSpec, seed_index: int) -> int:
    return int(route.seed + seed_index * SEED_STRIDE)


# --- one route -----------------------------------------------------------------------------------

class ControlDelay:
    """Latency-aware closed loop: a control computed at tick t takes effect once the agent's
    latency has elapsed in simulated time; the previous control holds meanwhile."""

    def __init__(self):
        self.pending: list[tuple[float, np.ndarray]] = []  # (time it takes effect [s], control)
        self.current = np.zeros(2)

    def push(self, t: float, latency_ms: float, control: np.ndarray) -> np.ndarray:
        """Queue the control computed at sim time t; returns the control to apply at t."""
        self.pending.append((t + latency_ms / 1000.0, control))
        while self.pending and self.pending[0][0] <= t + 1e-9:
            self.current = self.pending.pop(0)[1]
        return self.current


def delay_ticks(latency_ms: float) -> int:
    """How many ticks a control computed now waits before it applies."""
    return int(math.ceil(latency_ms / 1000.0 / DT - 1e-9))


def _check_control(c) -> np.ndarray:
    a = np.asarray(c, dtype=float).reshape(-1)
    if a.shape != (2,):
        raise ValueError(f"agent returned a control of shape {a.shape}, expected (2,)")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"agent returned a non-finite control {a.tolist()}")
    if np.any(np.abs(a) > 1.0 + 1e-6):
        raise ValueError(f"agent returned an out-of-range control {a.tolist()} (must be in [-1, 1])")
    return a


def run_route(agent, route: RouteSpec, seed_index: int = 0, latency: str = "off",
              video_path: str | None = None) -> EpisodeLog:
    """Drive one route with an agent; failures become records, never exceptions."""
    from eta_bench.scenarios.gym import make_env

    try:
        env = make_env(route)
        env.reset(seed=env_seed(route, seed_index))
    except Exception as exc:  # the scenario itself could not be built
        return _failed_log(route, seed_index, getattr(agent, "name", "agent"),
                           Termination.SIMULATION_CRASHED, f"{type(exc).__name__}: {exc}")
    name = getattr(agent, "name", "agent")
    try:
        if callable(getattr(agent, "reset", None)):
            agent.reset(route)
    except Exception as exc:
        return env.episode_log(name, Termination.AGENT_SETUP_FAILED, _one_line(exc))
    lat = parse_latency(latency)
    delay = ControlDelay()
    sensors = tuple(getattr(agent, "sensors", ()))
    privileged = bool(getattr(agent, "privileged", False))
    times: list[float] = []
    video = _Video(video_path, env) if video_path else None
    term, detail = None, ""
    try:
        while env.termination is None:
            obs = env.observation(sensors, privileged)
            t0 = time.perf_counter()
            try:
                ctrl = _check_control(agent.act(obs))
            except Exception as exc:
                term, detail = Termination.AGENT_CRASHED, _one_line(exc)
                break
            dt_ms = 1000.0 * (time.perf_counter() - t0)
            times.append(dt_ms)
            if lat is not None:
                ms = _critical_ms(agent, dt_ms) if lat == "measured" else lat
                ctrl = delay.push(obs.time, ms, ctrl)
            env.tick(ctrl)
            if video is not None:
                video.frame(agent)
    except Exception as exc:
        term, detail = Termination.SIMULATION_CRASHED, _one_line(exc)
    finally:
        if video is not None:
            video.close()
    extra = {"latency": _latency_figures(agent, times, latency)}
    return env.episode_log(name, term, detail, extra)


def _critical_ms(agent, wall_ms: float) -> float:
    """An agent that times its own critical path says so; otherwise the act() wall time."""
    fn = getattr(agent, "last_latency_ms", None)
    v = fn() if callable(fn) else None
    return float(v) if v is not None else wall_ms


def _latency_figures(agent, times: list[float], mode: str) -> dict:
    t = np.array(times[WARMUP_TICKS:] if len(times) > WARMUP_TICKS else times)
    out = {"mode": mode, "act_median_ms": float(np.median(t)) if t.size else None,
           "act_p95_ms": float(np.percentile(t, 95)) if t.size else None}
    info = agent.info() if callable(getattr(agent, "info", None)) else {}
    out.update(info or {})
    out["mode"] = mode  # the latency-aware setting of the run, whatever the agent reports
    # An agent that times its own critical path reports it; otherwise the act() wall time.
    out["median_ms"] = out.get("latency_ms_median", out["act_median_ms"])
    out["p95_ms"] = out.get("latency_ms_p95", out["act_p95_ms"])
    out["mean_ms"] = out["median_ms"]  # the leaderboard's Latency column
    return out


def _close(agent) -> None:
    fn = getattr(agent, "close", None)
    if callable(fn):
        fn()


def _one_line(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
    return f"{type(exc).__name__}: {exc}{where}".replace("\n", " ")[:500]


def _failed_log(route: RouteSpec, seed_index: int, agent: str, term: Termination,
                detail: str) -> EpisodeLog:
    """A record for a route whose run produced nothing (hung agent, broken scenario)."""
    length = 0.0
    try:
        from eta_bench.scenarios.gym import make_env

        env = make_env(route)
        env.reset(seed=env_seed(route, seed_index))
        length = float(env.world.route.length)
    except Exception:
        pass
    return EpisodeLog(route_id=route.route_id, scenario_type=route.type, scenario_index=route.index,
                      town=route.town, weather=route.weather, seed=env_seed(route, seed_index),
                      agent=agent, route_length=length, termination=term, trace=empty_trace(),
                      events=(), detail=detail)


class _Video:
    """Front camera and bird's-eye view side by side, with route, predicted path and events."""

    def __init__(self, path: str, env):
        import cv2

        self.cv2, self.env, self.path = cv2, env, path
        cam, bev = env.camera.cfg, env.bev.cfg
        self.h = max(cam.height * 2, bev.height)
        self.w = cam.width * 2 + bev.width
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.tmp = path + ".tmp.mp4"
        self.writer = cv2.VideoWriter(self.tmp, cv2.VideoWriter_fourcc(*"mp4v"), 20, (self.w, self.h))
        self.banner: list[tuple[int, str]] = []
        self.n_events = 0

    def frame(self, agent) -> None:
        from eta_bench.sim.bev import draw_path
        from eta_bench.sim.camera import project

        cv2, env = self.cv2, self.env
        e = env.world.ego
        pose = (float(e.position[0]), float(e.position[1]), float(e.heading))
        cam = env.render_camera()
        bev = env.render_bev()
        route = env.world.route
        i = int(env.monitor.progress_idx)
        draw_path(bev, env.bev.cfg, pose, route.points[i:i + 80], (0, 120, 255), thickness=2)
        path = getattr(agent, "predicted_path", None)
        if path is not None and len(path):
            p = np.asarray(path, dtype=float)[:, :2]
            c, s = np.cos(pose[2]), np.sin(pose[2])
            world = np.stack([pose[0] + p[:, 0] * c - p[:, 1] * s, pose[1] + p[:, 0] * s + p[:, 1] * c], 1)
            draw_path(bev, env.bev.cfg, pose, world, (255, 0, 255), thickness=1, dots=True)
            uv, depth = project(env.camera.cfg, pose[0], pose[1], pose[2], world)
            for (u, v), d in zip(uv, depth):
                if d > 0.5 and 0 <= u < cam.shape[1] and 0 <= v < cam.shape[0]:
                    cv2.circle(cam, (int(u), int(v)), 2, (255, 0, 255), -1)
        cam = cv2.resize(cam, (cam.shape[1] * 2, cam.shape[0] * 2), interpolation=cv2.INTER_NEAREST)
        canvas = np.zeros((self.h, self.w, 3), np.uint8)
        canvas[:cam.shape[0], :cam.shape[1]] = cam
        canvas[:bev.shape[0], cam.shape[1]:cam.shape[1] + bev.shape[1]] = bev
        events = env.monitor.events
        for ev in events[self.n_events:]:
            self.banner.append((env.world.tick, ev.kind.value))
        self.n_events = len(events)
        self.banner = [(t, k) for t, k in self.banner if env.world.tick - t < 40]
        y = cam.shape[0] + 18
        cv2.putText(canvas, f"t={env.world.time:5.1f}s v={e.speed:4.1f}m/s", (6, y),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        for t, k in self.banner:
            y += 16
            cv2.putText(canvas, f"! {k}", (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 60, 60), 1)
        self.writer.write(cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        self.writer.release()
        if os.path.exists(self.tmp):
            os.replace(self.tmp, self.path)


# --- lockstep batches ------------------------------------------------------------------------------

class _Drive:
    """One route in a batch slot: its env, latency delay, act() times and video."""

    def __init__(self, task, route: RouteSpec, seed_index: int, slot: int, agent, video_path):
        self.task, self.route, self.seed_index, self.slot, self.agent = task, route, seed_index, slot, agent
        self.env, self.video, self.delay, self.times = None, None, ControlDelay(), []
        self.video_path = video_path
        self.log: EpisodeLog | None = None  # set when the route has ended

    def end(self, term, detail: str, latency: str, batch_info: dict | None = None) -> None:
        if self.video is not None:
            self.video.close()
            self.video = None
        lat = _latency_figures(_SlotView(self.agent, self.slot), self.times, latency)
        if batch_info:  # one call served the whole batch: its time is no agent's latency
            lat.update(batch_info, batch_call_median_ms=lat.pop("act_median_ms"),
                       batch_call_p95_ms=lat.pop("act_p95_ms"), median_ms=None, p95_ms=None,
                       mean_ms=None)
        self.log = self.env.episode_log(getattr(self.agent, "name", "agent"), term, detail,
                                        {"latency": lat})


class _SlotView:
    """An agent seen as the agent of one slot: info() and predicted_path of that slot (an agent
    with act_batch may give them per slot as info_slot(slot) and predicted_paths[slot])."""

    def __init__(self, agent, slot: int):
        self._agent, self._slot = agent, slot

    def info(self) -> dict:
        fn = getattr(self._agent, "info_slot", None)
        if callable(fn):
            return fn(self._slot)
        fn = getattr(self._agent, "info", None)
        return fn() if callable(fn) else {}

    @property
    def predicted_path(self):
        paths = getattr(self._agent, "predicted_paths", None)
        if isinstance(paths, dict):
            return paths.get(self._slot)
        return getattr(self._agent, "predicted_path", None)


def has_act_batch(agent) -> bool:
    return callable(getattr(agent, "act_batch", None))


class Lockstep:
    """Up to `batch` routes driven tick by tick together by one worker.

    An agent with `act_batch(observations, slots) -> controls` (one row per observation; a row
    may be an Exception, which crashes that slot's route only) is called once per tick for all
    routes, after `reset_slot(slot, route)` at each route's start. Any other agent is called route
    by route: each slot has its own instance (`make_agent()`), so per-route state never mixes.
    A route that ends frees its slot; start() fills it with the next one.
    """

    def __init__(self, make_agent, batch: int, latency: str = "off", current=None):
        self.make_agent, self.batch, self.latency = make_agent, int(batch), latency
        first = make_agent()
        self.batched = has_act_batch(first)
        self.agents = [first] if self.batched else [first] + [None] * (self.batch - 1)
        self.slots: list[_Drive | None] = [None] * self.batch
        self.lat = parse_latency(latency)
        self.current = current  # shared value: the task whose act() runs now (-2: a batched call)
        self.sensors = tuple(getattr(first, "sensors", ()))
        self.privileged = bool(getattr(first, "privileged", False))

    @property
    def free(self) -> int:
        return sum(d is None for d in self.slots)

    @property
    def active(self) -> bool:
        return any(d is not None for d in self.slots)

    def agent_of(self, slot: int):
        if self.batched:
            return self.agents[0]
        if self.agents[slot] is None:
            self.agents[slot] = self.make_agent()
        return self.agents[slot]

    def start(self, task, route: RouteSpec, seed_index: int, video_path=None) -> EpisodeLog | None:
        """Put a route into a free slot; its log right away where it could not start."""
        from eta_bench.scenarios.gym import make_env

        slot = self.slots.index(None)
        agent = self.agent_of(slot)
        d = _Drive(task, route, seed_index, slot, agent, video_path)
        name = getattr(agent, "name", "agent")
        try:
            d.env = make_env(route)
            d.env.reset(seed=env_seed(route, seed_index))
        except Exception as exc:  # the scenario itself could not be built
            return _failed_log(route, seed_index, name, Termination.SIMULATION_CRASHED,
                               f"{type(exc).__name__}: {exc}")
        try:
            if self.batched:
                fn = getattr(agent, "reset_slot", None)
                if callable(fn):
                    fn(slot, route)
            elif callable(getattr(agent, "reset", None)):
                agent.reset(route)
        except Exception as exc:
            return d.env.episode_log(name, Termination.AGENT_SETUP_FAILED, _one_line(exc))
        if video_path:
            d.video = _Video(video_path, d.env)
        self.slots[slot] = d
        return None

    def step(self) -> list[_Drive]:
        """One tick of every route in the batch; returns the routes that ended (slots freed)."""
        live = [d for d in self.slots if d is not None]
        obs, ok = [], []
        for d in live:
            try:
                obs.append(d.env.observation(self.sensors, self.privileged))
                ok.append(d)
            except Exception as exc:
                d.end(Termination.SIMULATION_CRASHED, _one_line(exc), self.latency)
        controls: list = []
        if self.batched and ok:
            self._mark(-2)
            t0 = time.perf_counter()
            try:
                out = self.agents[0].act_batch(obs, [d.slot for d in ok])
                controls = list(out) if len(out) == len(ok) else [ValueError(
                    f"act_batch returned {len(out)} controls for {len(ok)} observations")] * len(ok)
            except Exception as exc:  # the batch call itself failed: no slot can be told apart
                controls = [exc] * len(ok)
            ms = 1000.0 * (time.perf_counter() - t0)
            for d in ok:
                d.times.append(ms)
        else:
            for d in ok:
                self._mark(d.task)
                t0 = time.perf_counter()
                try:
                    controls.append(d.agent.act(obs[len(controls)]))
                except Exception as exc:
                    controls.append(exc)
                d.times.append(1000.0 * (time.perf_counter() - t0))
        self._mark(-1)
        info = {"timing": "batched", "batch": self.batch} if self.batched and self.batch > 1 else None
        for d, o, c in zip(ok, obs, controls):
            try:
                if isinstance(c, BaseException):
                    raise c
                ctrl = _check_control(c)
            except Exception as exc:
                d.end(Termination.AGENT_CRASHED, _one_line(exc), self.latency, info)
                continue
            try:
                if self.lat is not None:
                    ms = _critical_ms(d.agent, d.times[-1]) if self.lat == "measured" else self.lat
                    ctrl = d.delay.push(o.time, ms, ctrl)
                d.env.tick(ctrl)
                if d.video is not None:
                    d.video.frame(_SlotView(d.agent, d.slot))
            except Exception as exc:
                d.end(Termination.SIMULATION_CRASHED, _one_line(exc), self.latency, info)
                continue
            if d.env.termination is not None:
                d.end(None, "", self.latency, info)
        ended = [d for d in live if d.log is not None]
        for d in ended:
            self.slots[d.slot] = None
        return ended

    def _mark(self, task) -> None:
        if self.current is not None:
            self.current.value = task if isinstance(task, int) else -1

    def close(self) -> None:
        for a in self.agents:
            if a is not None:
                _close(a)


def drive_batched(lock: "Lockstep", tasks):
    """Drive tasks [(key, route, seed index, video path)] through a Lockstep, its slots refilled
    as routes end; yields (key, EpisodeLog) in the order the routes end."""
    todo = collections.deque(tasks)
    while todo or lock.active:
        while todo and lock.free:
            key, route, k, video = todo.popleft()
            log = lock.start(key, route, k, video)
            if log is not None:
                yield key, log
        for d in lock.step():
            yield d.task, d.log


def _batch_worker_main(conn, agent_spec: str, latency: str, batch: int, current) -> None:
    """A batched worker: up to `batch` routes at a time, in lockstep; sends (task id, log dict)
    as each ends. Messages in: (task id, route dict, seed index, video path), or None to stop."""
    pool.worker_setup()
    from eta_bench.agents.base import load_agent

    try:
        lock, err = Lockstep(lambda: load_agent(agent_spec), batch, latency, current), None
    except Exception as exc:
        lock, err = None, _one_line(exc)
    while True:
        while lock is None or not lock.active or conn.poll(0):
            msg = conn.recv()
            if msg is None:
                if lock is not None:
                    lock.close()
                return
            task, route_d, k, video = msg
            route = RouteSpec(**route_d)
            if lock is None:
                log = _failed_log(route, k, agent_spec, Termination.AGENT_SETUP_FAILED, err)
            else:
                log = lock.start(task, route, k, video)
            if log is not None:
                conn.send((task, log.to_dict()))
            if lock is not None and not lock.free:
                break
        for d in lock.step():
            conn.send((d.task, d.log.to_dict()))


def iter_local_batched(tasks: list[tuple[RouteSpec, int, str | None]], cfg: RunConfig, agent_name: str):
    """Run tasks in cfg.workers worker processes of cfg.batch lockstep slots each; yields (route,
    seed_index, EpisodeLog) as routes end. A worker that dies or passes the wall-clock limit on a
    route is replaced: the route whose act() it was in fails (all its routes where it was in a
    batched call or in the simulator), the others of its batch are driven again from the start."""
    ctx = pool.context()
    jobs = {i: t for i, t in enumerate(tasks)}
    queue = collections.deque(jobs)
    # A worker drives up to `batch` routes tick by tick together, so each takes up to `batch`
    # times its own wall time: the limit of a route grows with them.
    limit = cfg.route_timeout * cfg.batch

    def start():
        current = ctx.Value("q", -1, lock=False)
        w = pool.start_worker(ctx, _batch_worker_main, (cfg.agent, cfg.latency, cfg.batch, current))
        w.task, w.current = {}, current  # task id -> time sent
        return w

    workers = [start() for _ in range(max(1, min(cfg.workers, len(queue))))]
    try:
        while queue or any(w.task for w in workers):
            sent = True
            while queue and sent:  # round robin, so that the workers share the routes
                sent = False
                for w in workers:
                    if queue and len(w.task) < cfg.batch:
                        i = queue.popleft()
                        route, k, video = jobs[i]
                        w.task[i] = time.monotonic()
                        w.conn.send((i, route.to_dict(), k, video))
                        sent = True
            for n, w in enumerate(workers):
                if not w.task:
                    continue
                try:
                    got = w.conn.poll(0.01)
                    reply = w.conn.recv() if got else None
                    why = None
                except (EOFError, OSError):
                    got, reply, why = True, None, pool.DIED
                if reply is not None:
                    i, logd = reply
                    w.task.pop(i, None)
                    route, k, _ = jobs[i]
                    yield route, k, EpisodeLog.from_dict(logd)
                    continue
                late = [i for i, t0 in w.task.items() if time.monotonic() - t0 > limit]
                if why is None and w.proc.is_alive() and not late:
                    continue
                why = why or (f"agent exceeded the per-route wall-clock limit of {limit:.0f} s "
                              f"({cfg.route_timeout:.0f} s a route, {cfg.batch} routes a tick)"
                              if w.proc.is_alive() else pool.DIED)
                if why == pool.DIED:
                    why = "worker process died"
                cur = int(w.current.value)
                blamed = [cur] if cur in w.task else list(w.task)
                pool.stop_worker(w, kill=True)
                for i in w.task:
                    if i not in blamed:
                        queue.appendleft(i)  # driven again from its start in a fresh worker
                workers[n] = start()
                for i in blamed:
                    route, k, _ = jobs[i]
                    yield route, k, _failed_log(route, k, agent_name, Termination.AGENT_CRASHED, why)
    finally:
        for w in workers:
            pool.stop_worker(w)


# --- workers ------------------------------------------------------------------------------------

def _worker_main(conn, agent_spec: str, latency: str) -> None:
    """A worker process: loads the agent once, then runs the routes it is sent."""
    pool.worker_setup()
    from eta_bench.agents.base import load_agent

    try:
        agent = load_agent(agent_spec)
        err = None
    except Exception as exc:
        agent, err = None, _one_line(exc)
    while True:
        msg = conn.recv()
        if msg is None:
            break
        route_d, seed_index, video_path = msg
        route = RouteSpec(**route_d)
        if agent is None:
            log = _failed_log(route, seed_index, agent_spec, Termination.AGENT_SETUP_FAILED, err)
        else:
            log = run_route(agent, route, seed_index, latency, video_path)
        conn.send(log.to_dict())
    if agent is not None:
        _close(agent)


def iter_local(tasks: list[tuple[RouteSpec, int, str | None]], cfg: RunConfig, agent_name: str):
    """Run tasks in worker processes; yields (route, seed_index, EpisodeLog) as they finish.
    A route whose worker died or outlived the wall-clock limit becomes an agent-crashed record."""
    ctx = pool.context()

    def start() -> pool.Slot:
        return pool.start_worker(ctx, _worker_main, (cfg.agent, cfg.latency))

    jobs = [((route, k), (route.to_dict(), k, video)) for route, k, video in tasks]
    for (route, k), reply, why in pool.iter_pool(jobs, start, cfg.workers, cfg.route_timeout):
        if why is None:
            yield route, k, EpisodeLog.from_dict(reply)
        else:
            why = why if why == pool.DIED else f"agent {why}"
            yield route, k, _failed_log(route, k, agent_name, Termination.AGENT_CRASHED, why)


class _RayWorker:
    """A Ray actor: loads the agent once, then drives the routes it is sent, as a local worker
    does (an agent's set-up, its checkpoint, traces and f_large process, is paid once per
    worker, not per route)."""

    def __init__(self, agent_spec: str, latency: str):
        from eta_bench.agents.base import load_agent

        self.spec, self.latency = agent_spec, latency
        try:
            self.agent, self.err = load_agent(agent_spec), None
        except Exception as exc:
            self.agent, self.err = None, _one_line(exc)

    def drive(self, route_d: dict, seed_index: int, video: str | None) -> dict:
        route = RouteSpec(**route_d)
        if self.agent is None:
            return _failed_log(route, seed_index, self.spec, Termination.AGENT_SETUP_FAILED,
                               self.err).to_dict()
        return run_route(self.agent, route, seed_index, self.latency, video).to_dict()

    def drive_many(self, tasks: list, batch: int) -> list[dict]:
        """Routes [(route dict, seed index, video)] in lockstep batches of `batch` (the first
        slot's agent is this actor's own); their logs in the order given."""
        from eta_bench.agents.base import load_agent

        if self.agent is None:
            return [self.drive(*t) for t in tasks]
        if getattr(self, "_lockstep", None) is None:
            spare = [self.agent]
            self._lockstep = Lockstep(lambda: spare.pop() if spare else load_agent(self.spec),
                                      batch, self.latency)
        logs = dict(drive_batched(self._lockstep, [(i, RouteSpec(**r), k, v)
                                                    for i, (r, k, v) in enumerate(tasks)]))
        return [logs[i].to_dict() for i in range(len(tasks))]

    def close(self) -> None:
        lock = getattr(self, "_lockstep", None)
        if lock is not None:
            lock.close()  # its first agent is self.agent
            self._lockstep, self.agent = None, None
        if self.agent is not None:
            _close(self.agent)
            self.agent = None


RAY_START_S = 120.0  # [s] allowed on top of --route-timeout for a worker's start and agent set-up


def iter_ray(tasks, cfg: RunConfig, agent_name: str):
    """The same routes on the Ray cluster this process is connected to (or a local one started
    here), spread over cfg.workers actors that each keep their agent. A route past the wall-clock
    limit (plus RAY_START_S on an actor's first route) or whose actor died counts as crashed, and
    its actor is replaced."""
    try:
        import ray
    except ImportError:
        raise RunError("--backend ray needs Ray: pip install 'eta-bench[ray]'") from None
    if not ray.is_initialized():
        ray.init(num_cpus=cfg.workers, include_dashboard=False, log_to_driver=False)
    actor_cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_RayWorker)
    if cfg.batch > 1:
        yield from _iter_ray_batched(ray, actor_cls, tasks, cfg, agent_name)
        return
    todo = collections.deque(tasks)
    free = [actor_cls.remote(cfg.agent, cfg.latency) for _ in range(max(1, min(cfg.workers, len(todo))))]
    running: dict = {}  # ref -> (actor, route, seed index, time sent)
    warm: set[int] = set()  # id() of the actors that have driven a route (their start is behind them)
    try:
        while todo or running:
            while todo and free:
                actor = free.pop()
                route, k, video = todo.popleft()
                running[actor.drive.remote(route.to_dict(), k, video)] = (actor, route, k, time.monotonic())
            done, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
            for ref in done:
                actor, route, k, _ = running.pop(ref)
                try:
                    log = EpisodeLog.from_dict(ray.get(ref))
                    free.append(actor)
                    warm.add(id(actor))
                except Exception as exc:  # the actor died with the route
                    log = _failed_log(route, k, agent_name, Termination.AGENT_CRASHED, _one_line(exc))
                    ray.kill(actor)
                    warm.discard(id(actor))  # its id may pass to the replacement
                    free.append(actor_cls.remote(cfg.agent, cfg.latency))
                yield route, k, log
            now = time.monotonic()
            for ref, (actor, route, k, sent) in list(running.items()):
                if now - sent > cfg.route_timeout + (0.0 if id(actor) in warm else RAY_START_S):
                    del running[ref]
                    ray.kill(actor)
                    warm.discard(id(actor))
                    free.append(actor_cls.remote(cfg.agent, cfg.latency))
                    yield route, k, _failed_log(route, k, agent_name, Termination.AGENT_CRASHED,
                                                "Ray task exceeded the wall-clock limit")
    finally:
        _release(ray, free, [v[0] for v in running.values()])


def _release(ray, free: list, busy: list) -> None:
    """Close the idle Ray actors (30 s each at most), then kill every actor, busy ones too."""
    for actor in free:
        try:
            ray.get(actor.close.remote(), timeout=30)
        except Exception:
            pass
    for actor in free + busy:
        ray.kill(actor)


RAY_CHUNK_BATCHES = 2  # a Ray task of a batched run holds this many batches of routes


def _iter_ray_batched(ray, actor_cls, tasks, cfg: RunConfig, agent_name: str):
    """Batched runs on Ray: each actor task drives a chunk of routes in lockstep (slots refilled
    within the chunk). An actor that dies or outlives the chunk's limit (route_timeout x batch per
    batch of the chunk) costs the chunk's routes; an agent that raises costs its route only."""
    size = cfg.batch * RAY_CHUNK_BATCHES
    chunks = collections.deque(tasks[i:i + size] for i in range(0, len(tasks), size))
    free = [actor_cls.remote(cfg.agent, cfg.latency) for _ in range(max(1, min(cfg.workers, len(chunks))))]
    running: dict = {}  # ref -> (actor, chunk, time sent, limit)
    try:
        while chunks or running:
            while chunks and free:
                actor, chunk = free.pop(), chunks.popleft()
                msg = [(route.to_dict(), k, video) for route, k, video in chunk]
                # each batch of the chunk: B routes a tick, each up to B times its own time
                limit = cfg.route_timeout * cfg.batch * -(-len(chunk) // cfg.batch) + RAY_START_S
                running[actor.drive_many.remote(msg, cfg.batch)] = (actor, chunk, time.monotonic(), limit)
            done, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
            for ref in done:
                actor, chunk, _, _ = running.pop(ref)
                try:
                    logs = [EpisodeLog.from_dict(d) for d in ray.get(ref)]
                    free.append(actor)
                except Exception as exc:  # the actor died with the chunk
                    logs = [_failed_log(r, k, agent_name, Termination.AGENT_CRASHED, _one_line(exc))
                            for r, k, _ in chunk]
                    ray.kill(actor)
                    free.append(actor_cls.remote(cfg.agent, cfg.latency))
                for (route, k, _), log in zip(chunk, logs):
                    yield route, k, log
            now = time.monotonic()
            for ref, (actor, chunk, sent, limit) in list(running.items()):
                if now - sent > limit:
                    del running[ref]
                    ray.kill(actor)
                    free.append(actor_cls.remote(cfg.agent, cfg.latency))
                    for route, k, _ in chunk:
                        yield route, k, _failed_log(route, k, agent_name, Termination.AGENT_CRASHED,
                                                    "Ray task exceeded the wall-clock limit")
    finally:
        _release(ray, free, [v[0] for v in running.values()])


# --- the run ------------------------------------------------------------------------------------

@dataclass
class RunSummary:
    out: str
    results: str
    done: int
    total: int
    skipped: int
    driving_score: float
    success_rate: float
    wall_s: float
    sim_s: float
    records: list = field(default_factory=list)


def save_log(log: EpisodeLog, out: Path, seed_index: int) -> Path:
    path = out / "logs" / f"{log.route_id}_rep{seed_index}.json.gz"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with gzip.open(tmp, "wt") as f:
        json.dump(log.to_dict(), f)
    os.replace(tmp, path)
    return path


def load_log(path: str | Path) -> EpisodeLog:
    with gzip.open(path, "rt") as f:
        return EpisodeLog.from_dict(json.load(f))


def run(cfg: RunConfig) -> RunSummary:
    """Run a suite with an agent; results are written route by route (atomically)."""
    from eta_bench.agents.base import load_agent
    from eta_bench.results import RunResults, seed_files
    from eta_bench.scenarios.suites import load_suite

    suite = load_suite(cfg.suite)
    if cfg.routes:
        suite = suite.select(list(cfg.routes))
    probe = load_agent(cfg.agent)  # fail early, in this process, on a bad agent
    agent_name = probe.name
    sensors = list(getattr(probe, "sensors", ()))
    _close(probe)
    out = Path(cfg.out)
    if RunResults.exists(out) and not cfg.resume:
        raise RunError(f"{RunResults.exists(out)} exists: pass --resume to continue that run, "
                       "or choose another --out")
    resolved = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    resolved["agent_name"] = agent_name
    had = len(seed_files(out))
    if had > cfg.seeds:  # more seeds may be added to a run on resume, none taken away
        raise RunError(f"{out} holds {had} seeds per route: resume it with --seeds >= {had}")
    rf = RunResults.open(out, suite=suite.name, n_routes=len(suite), n_seeds=cfg.seeds,
                         agent=agent_name, config=_run_identity(resolved), sensors=sensors,
                         comfort_mode=cfg.comfort_mode,
                         extra={"latency_mode": cfg.latency, "batch": cfg.batch})
    (out / "config.json").write_text(json.dumps(resolved, indent=2))
    done = rf.done_keys()
    tasks = []
    for route in suite.routes:
        for k in range(cfg.seeds):
            if (route.route_id, env_seed(route, k)) in done:
                continue
            video = str(out / "videos" / f"{route.route_id}_rep{k}.mp4") if cfg.video else None
            tasks.append((route, k, video))
    skipped = len(suite) * cfg.seeds - len(tasks)
    if cfg.backend == "ray":
        it = iter_ray(tasks, cfg, agent_name)
    elif cfg.batch > 1:
        it = iter_local_batched(tasks, cfg, agent_name)
    else:
        it = iter_local(tasks, cfg, agent_name)
    t0 = time.perf_counter()
    sim_s = 0.0
    bar = _progress(len(suite) * cfg.seeds, skipped, cfg.progress)
    for route, k, log in it:
        save_log(log, out, k)
        rf.add(log, seed_index=k)
        sim_s += log.duration_game
        bar.update(rf)
    bar.close()
    for f in rf.files:
        f.data = _sorted(f.data, suite, cfg.seeds)
    rf.write()
    from eta_bench.metrics.route import is_success

    total = len(suite) * cfg.seeds
    # Over all routes x seeds, missing records counting 0 (the leaderboard gives per-seed stds).
    ds = sum(r["scores"]["score_composed"] for r in rf.records) / max(total, 1)
    sr = 100.0 * sum(bool(is_success(r)) for r in rf.records) / max(total, 1)
    return RunSummary(out=str(out), results=str(out), done=len(rf.records), total=total,
                      skipped=skipped, driving_score=float(ds), success_rate=float(sr),
                      wall_s=time.perf_counter() - t0, sim_s=sim_s, records=rf.records)


def _run_identity(resolved: dict) -> dict:
    """What must match for --resume to continue a run (not workers, backend or progress; seeds may
    grow: the records are keyed by route and env seed, so a resume with more seeds adds the rest)."""
    keys = ("agent", "suite", "routes", "latency", "comfort_mode")
    return {k: resolved[k] for k in keys}


def _sorted(data: dict, suite, seeds: int) -> dict:
    from eta_bench.results import record_key, refresh

    order = {(r.route_id, env_seed(r, k)): i * seeds + k for i, r in enumerate(suite.routes)
             for k in range(seeds)}
    recs = sorted(data["_checkpoint"]["records"], key=lambda r: order.get(record_key(r), 1 << 30))
    return refresh({**data, "_checkpoint": {**data["_checkpoint"], "records": recs}})


class _progress:
    """tqdm bar with routes done, ETA and the running DS / SR."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit="route", dynamic_ncols=True,
                            file=sys.stderr)

    def update(self, rf) -> None:
        if self.bar is None:
            return
        recs = rf.records
        ds = np.mean([r["scores"]["score_composed"] for r in recs]) if recs else 0.0
        sr = 100.0 * np.mean([bool((r.get("eta_bench") or {}).get("success")) for r in recs]) if recs else 0.0
        self.bar.set_postfix_str(f"DS {ds:.1f} SR {sr:.0f}%")
        self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
