"""`eta-bench report`: a static site of results (leaderboard, runs, routes, comparisons)."""
from __future__ import annotations

import functools
import http.server
import itertools
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import jinja2

import eta_bench
from eta_bench.leaderboard import ABILITY_COLUMNS, _ABILITY_TITLES, _MAIN
from eta_bench.metrics import tables as T
from eta_bench.record import TICK_HZ
from eta_bench.report import plots
from eta_bench.report.model import COMPARE_DS, Route, Run, differences, load_runs
from eta_bench.results import ResultsError

_HERE = Path(__file__).parent


def _env() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(_HERE / "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = lambda v, d=2: "-" if v is None else f"{v:.{d}f}"
    return env


def _cell(row, key, ability: bool = False) -> dict:
    mean = row["abilities"][key] if ability else row[key]
    std = row["std"]["abilities"][key] if ability else row["std"][key]
    if mean is None:
        return {"text": "-", "sort": ""}
    text = f"{mean:.2f}" + (f" ± {std:.2f}" if row["seeds"] > 1 and std is not None else "")
    return {"text": text, "sort": f"{mean:.6f}"}


def _route_geometry(route: Route, suite: str | None):
    """The route's 1 m points rebuilt from its suite, only where the record was driven in this
    world version (another world's roads may differ); None where it cannot be rebuilt."""
    if route.world_version != eta_bench.world_version or not suite:
        return None
    import numpy as np

    from eta_bench.scenarios.gym import route_builder
    from eta_bench.scenarios.suites import load_suite

    try:
        spec = {r.route_id: r for r in _suite_routes(suite, load_suite)}.get(route.route)
        if spec is None:
            return None
        world = route_builder(spec)({}, np.random.RandomState(spec.seed))
    except Exception:  # a suite file moved or changed since the run: draw without the route
        return None
    return None if world.route is None else np.asarray(world.route.points)


@functools.lru_cache(maxsize=16)
def _suite_routes(suite: str, load_suite):
    return tuple(load_suite(suite).routes)


def build_site(paths: Sequence[str], out: str | os.PathLike, *, comfort_mode: str = "b2d",
               mixed_versions: bool = False, n_routes: int | None = None) -> Path:
    """Write the site into `out` (created; its index.html is the leaderboard) and return it."""
    for p in paths:
        if not os.path.exists(p):
            raise ResultsError(f"{p}: results not found")
    runs = load_runs(paths, comfort_mode=comfort_mode, mixed_versions=mixed_versions,
                     n_routes=n_routes)
    if not runs:
        raise ResultsError(f"{' '.join(map(str, paths))}: no results files found")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copytree(_HERE / "static", out / "static", dirs_exist_ok=True)
    env = _env()
    rows = [r.row for r in runs]
    plots.ds_vs_latency(rows, out / "ds_vs_latency.svg")
    pairs = [(a, b) for a, b in itertools.combinations(runs, 2)
             if a.row["suite"] == b.row["suite"]]
    main_cols = [{"key": k, "title": t} for k, t in _MAIN]
    ab_cols = [{"key": a, "title": _ABILITY_TITLES[a]} for a in ABILITY_COLUMNS]
    table = [{"run": run, "main": [_cell(run.row, k) for k, _ in _MAIN],
              "ab": [_cell(run.row, a, ability=True) for a in ABILITY_COLUMNS]} for run in runs]
    (out / "index.html").write_text(env.get_template("leaderboard.html").render(
        root="", title="Leaderboard", table=table, main_cols=main_cols, ab_cols=ab_cols,
        pairs=[(a.index, b.index, f"{a.name} vs {b.name} ({a.row['suite']})") for a, b in pairs],
        comfort_mode=comfort_mode, notes=[f"{r.name} on {r.row['suite']}: {r.row['missing_records']} "
                                          "route record(s) missing, counted as DS 0 and failures"
                                          for r in runs if r.row.get("missing_records")]),
        encoding="utf-8")
    for run in runs:
        _write_run(env, run, out)
    for a, b in pairs:
        (out / f"compare_{a.index}_{b.index}.html").write_text(env.get_template("compare.html").render(
            root="", title=f"{a.name} vs {b.name}", a=a, b=b, diffs=differences(a, b),
            threshold=COMPARE_DS, common=len({r.key for r in a.routes} & {r.key for r in b.routes})),
            encoding="utf-8")
    return out


def _write_run(env: jinja2.Environment, run: Run, out: Path) -> None:
    d = out / f"run{run.index}"
    d.mkdir(parents=True, exist_ok=True)
    by_kind, by_type = run.lost_by("kind"), run.lost_by("type")
    plots.ds_lost(by_kind, by_type, d / "ds_lost.svg")
    routes = sorted(run.routes, key=lambda r: (r.route, r.seed_no))
    (d / "index.html").write_text(env.get_template("run.html").render(
        root="../", title=run.name, run=run, routes=routes, by_kind=by_kind, by_type=by_type,
        types=sorted({r.type for r in routes}), statuses=sorted({r.status for r in routes}),
        abilities=T.ABILITY_NAMES), encoding="utf-8")
    suite = run.row["suite"]
    for r in routes:
        _write_route(env, run, r, suite, out)


def _write_route(env: jinja2.Environment, run: Run, r: Route, suite: str, out: Path) -> None:
    page = out / r.page
    stem = page.stem
    xy = r.trajectory()
    marks = r.marks()
    bev = speed = video = route_xy = None
    if xy is not None or marks:
        route_xy = _route_geometry(r, suite)
        plots.trajectory(xy, route_xy, marks, page.with_name(stem + "_bev.svg"))
        bev = stem + "_bev.svg"
    if xy is not None and len(xy[0]) > 1:
        plots.speed(xy, TICK_HZ, page.with_name(stem + "_speed.svg"))
        speed = stem + "_speed.svg"
    if r.video_path().is_file():
        shutil.copyfile(r.video_path(), page.with_name(stem + ".mp4"))
        video = stem + ".mp4"
    eta = r.record.get("eta_bench") or {}
    page.write_text(env.get_template("route.html").render(
        root="../", title=f"{run.name}: {r.route}", run=run, r=r, bev=bev,
        route_drawn=route_xy is not None, speed=speed, video=video,
        marks=marks, lost=r.ds_lost(), rerun=r.rerun(run.config, suite), detail=eta.get("detail"),
        meta=r.record.get("meta") or {}, eta=eta), encoding="utf-8")


def serve(directory: str | os.PathLike, port: int) -> None:
    """Serve `directory` on localhost:`port` until interrupted (standard library only)."""
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(directory))
    with http.server.ThreadingHTTPServer(("127.0.0.1", port), handler) as httpd:
        print(f"serving {directory} at http://127.0.0.1:{httpd.server_address[1]}/ (Ctrl-C stops)",
              flush=True)
        try:
            httpd.serve_forever()
        except KeyboardInterrupt:
            pass
