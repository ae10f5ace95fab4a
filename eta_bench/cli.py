"""The eta-bench command line: each subcommand parses arguments and calls one library function."""
from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # "dummy" makes highway-env render black

EXIT_USAGE = 2


class UsageError(Exception):
    """A user error: printed as one line, exit code 2."""


def _user_errors():
    from eta_bench.agents.base import AgentError
    from eta_bench.results import ResultsError
    from eta_bench.runner import RunError
    from eta_bench.scenarios.registry import ScenarioError

    errs = [AgentError, ResultsError, RunError, ScenarioError, UsageError]
    try:
        from eta_bench.train import TrainError

        errs.append(TrainError)
    except ImportError:
        pass
    try:
        from eta_bench.data.collect import CollectError
        from eta_bench.data.shards import ShardError

        errs += [CollectError, ShardError]
    except ImportError:
        pass
    try:
        from eta_bench.regress import BaselineError

        errs.append(BaselineError)
    except ImportError:
        pass
    return tuple(errs)


# --- scenarios -------------------------------------------------------------------------------------

def cmd_scenarios(a) -> int:
    from eta_bench.scenarios import registry
    from eta_bench.scenarios.suites import load_suite

    if a.preview:
        from eta_bench.scenarios.preview import preview

        if not a.out:
            raise UsageError("--preview needs --out FILE.png")
        path = preview(a.preview, a.out, seconds=a.seconds)
        print(path)
        return 0
    if a.fresh is not None:
        from pathlib import Path

        from eta_bench.scenarios.suites import fresh_suite, write_suite

        if not a.out or not a.out.endswith(".toml"):
            raise UsageError("--fresh needs --out FILE.toml")
        routes = fresh_suite(a.fresh, a.seed)
        name = f"fresh{a.fresh}_seed{a.seed}"
        write_suite(Path(a.out), name, f"{a.fresh} routes per type drawn anew (seed {a.seed}): "
                    "not a baseline", routes)
        print(f"{name}: {len(routes)} routes -> {a.out}")
        return 0
    if a.suite:
        suite = load_suite(a.suite)
        rows = [{"route_id": r.route_id, "type": r.type, "abilities": list(registry.get(r.type).abilities),
                 "town": r.town, "weather": r.weather, "seed": r.seed, "params": r.params}
                for r in suite.routes]
        if a.json:
            print(json.dumps(rows, indent=1))
        else:
            print(f"{suite.name}: {len(rows)} routes ({suite.path})")
            for r in rows:
                print(f"  {r['route_id']:>6}  {r['type']:<42} {r['town']:<9} seed {r['seed']}")
        return 0
    types = registry.all_types()
    rows = [{"type": n, "abilities": list(st.abilities),
             "params": {k: rg.describe() for k, rg in st.ranges.items()},
             "bench2drive": st.bench2drive, "approximates": st.approximates}
            for n, st in types.items()]
    if a.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            print(f"{r['type']:<42} {', '.join(r['abilities'])}")
        print(f"{len(rows)} scenario types")
    return 0


# --- run -------------------------------------------------------------------------------------------

def cmd_run(a) -> int:
    from eta_bench.runner import RunConfig, run

    out = a.out or os.path.join("runs", f"{os.path.splitext(os.path.basename(a.agent))[0]}_"
                                        f"{os.path.splitext(os.path.basename(a.suite))[0]}")
    routes = tuple(x for x in (a.routes or "").split(",") if x) or None
    cfg = RunConfig(agent=a.agent, suite=a.suite, out=out, routes=routes, seeds=a.seeds,
                    workers=a.workers, resume=a.resume, video=a.video, backend=a.backend,
                    route_timeout=a.route_timeout, latency=a.latency, comfort_mode=a.comfort,
                    progress=not a.quiet, batch=a.batch)
    s = run(cfg)
    print(f"{s.done}/{s.total} routes in {s.out}: DS {s.driving_score:.2f}, SR {s.success_rate:.1f} %, "
          f"wall {s.wall_s:.1f} s, {s.sim_s / max(s.wall_s, 1e-9):.1f} simulated s per wall s"
          + (f" ({s.skipped} resumed)" if s.skipped else ""))
    print(f"results: {s.results}")
    return 0


# --- leaderboard and check -------------------------------------------------------------------------

def _read_results(paths, read):
    """`read()` of results that must exist, its warnings printed as lines on stderr."""
    import warnings

    for p in paths:
        if not os.path.exists(p):
            raise UsageError(f"results not found: {p}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = read()
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return value


def cmd_leaderboard(a) -> int:
    from eta_bench.leaderboard import format_table, load_rows, plot_ds_vs_latency

    rows = _read_results(a.results, lambda: load_rows(a.results, n_routes=a.n_routes,
                                                      comfort_mode=a.comfort,
                                                      mixed_versions=a.mixed_versions))
    if not rows:
        raise UsageError(f"no results found in {' '.join(a.results)}")
    print(format_table(rows, a.format))
    if a.plot:
        print(f"plot: {plot_ds_vs_latency(rows, a.plot)}", file=sys.stderr)
    return 0


def cmd_failures(a) -> int:
    from eta_bench.failures import failure_table
    from eta_bench.leaderboard import _records_of

    records = _read_results(a.results, lambda: _records_of(a.results))
    if not records:
        raise UsageError(f"no route records in {' '.join(a.results)}")
    print(failure_table(records))
    return 0


def cmd_compare(a) -> int:
    from eta_bench.compare import compare, format_comparison
    from eta_bench.leaderboard import _records_of

    if a.resamples < 100:
        raise UsageError(f"--resamples must be at least 100, got {a.resamples}")
    ra = _read_results([a.a], lambda: _records_of(a.a))
    rb = _read_results([a.b], lambda: _records_of(a.b))
    try:
        result = compare(ra, rb, a.resamples, a.seed)
    except ValueError as exc:
        raise UsageError(f"{a.a} and {a.b}: {exc}") from None
    print(json.dumps(result, indent=1) if a.json else format_comparison(a.a, a.b, result))
    return 0


def cmd_report(a) -> int:
    from eta_bench.report import build_site, serve

    out = _read_results(a.results, lambda: build_site(a.results, a.out, comfort_mode=a.comfort,
                                                      mixed_versions=a.mixed_versions,
                                                      n_routes=a.n_routes))
    print(f"site: {out / 'index.html'}")
    if a.serve is not None:
        serve(out, a.serve)
    return 0


def cmd_check(a) -> int:
    from eta_bench.regress import check, format_check_table, make_baseline, save_baseline

    if not os.path.exists(a.results):
        raise UsageError(f"results not found: {a.results}")
    if a.same_as:
        if a.baseline or a.write_baseline:
            raise UsageError("--same-as compares two runs; it takes no --baseline or --write-baseline")
        return _check_same(a.results, a.same_as)
    if not a.baseline:
        raise UsageError("check needs --baseline (or --same-as)")
    if a.write_baseline:
        path = save_baseline(make_baseline([a.results], comfort_mode=a.comfort), a.baseline)
        print(f"baseline written: {path}")
        return 0
    ok, rows = check([a.results], a.baseline)
    print(format_check_table(rows))
    print("regression check: " + ("PASS" if ok else "FAIL"))
    return 0 if ok else 1


def _check_same(path: str, other: str) -> int:
    from eta_bench.results import driving_differences, load_results

    def load(p):
        if not os.path.exists(p):
            raise UsageError(f"results not found: {p}")
        return load_results(p)  # a run folder reads as all its seeds

    n, differ = driving_differences(load(path), load(other))
    if n == 0:
        raise UsageError(f"{path} and {other} have no route in common")
    print(f"{n} routes in both; driven differently: {len(differ)}" + (f" ({', '.join(differ[:5])}"
          f"{', ...' if len(differ) > 5 else ''})" if differ else ""))
    return 0 if not differ else 1


# --- demonstrations ---------------------------------------------------------------------------------

def cmd_collect(a) -> int:
    from eta_bench.data.collect import collect

    routes = [x for x in (a.routes or "").split(",") if x] or None
    s = collect(a.suite, a.out, workers=a.workers, resume=a.resume, agent=a.agent, routes=routes,
                progress=not a.quiet)
    print(f"{s['frames']} frames from {s['routes']} routes in {s['wall_s']:.0f} s "
          f"({s['frames_per_s_per_worker']:.1f} frames/s per worker, {s['workers']} workers); "
          f"{s['total_frames']} frames in {s['out']}"
          + (f"; {len(s['failed'])} routes gave no frames" if s["failed"] else ""))
    return 0


def cmd_show_sample(a) -> int:
    from eta_bench.data.show import show_sample

    try:
        print(show_sample(a.data, a.index, a.out))
    except IndexError as exc:
        raise UsageError(f"{a.data}: {exc}") from None
    return 0


# --- bench ------------------------------------------------------------------------------------------

def cmd_bench(a) -> int:
    if a.what == "sim":
        from eta_bench.bench import bench_sim

        res = bench_sim(ticks=a.ticks or 400)
    elif a.what == "agents":
        from eta_bench.agents.eta import bench_agents

        if a.hz < 0:
            raise UsageError(f"--hz must be >= 0, got {a.hz}")
        names = a.agents.split(",") if a.agents else None
        if names:
            from eta_bench.agents.eta import VARIANTS

            bad = [n for n in names if n not in VARIANTS]
            if bad:
                raise UsageError(f"--agents: unknown variant '{bad[0]}' (one of {', '.join(VARIANTS)})")
        res = bench_agents(ticks=a.ticks or 100, agents=names, hz=a.hz or None)
    elif a.what == "runs":
        from eta_bench.bench import bench_runs

        if a.batch < 2 or a.workers < 1:
            raise UsageError(f"bench runs: --batch must be >= 2 and --workers >= 1 "
                             f"(got {a.batch}, {a.workers})")
        names = a.agents.split(",") if a.agents else ["async", "base", "mlp"]
        res = bench_runs(names, suite=a.suite, workers=a.workers, batch=a.batch, routes=a.routes)
        if not a.json:
            for r in res:
                print(f"{r['agent']:>10} on {r['suite']} ({r['routes']} routes, {r['workers']} workers): "
                      f"unbatched {r['wall_s_unbatched']:.1f} s, --batch {r['batch']} "
                      f"{r['wall_s_batched']:.1f} s, throughput x{r['throughput_ratio']:.2f}, "
                      f"routes driven differently: {r['routes_driven_differently']}")
            return 0
    else:
        raise UsageError(f"unknown benchmark '{a.what}'")
    if a.json:
        print(json.dumps(res, indent=2))
    elif isinstance(res, list):
        cols = ("agent", "latency_ms_median", "latency_ms_p95", "cpu_ms_median", "large_encoder_frames_per_s")
        print("  ".join(f"{c:>26}" for c in cols))
        for r in res:
            print("  ".join(f"{r[c]:>26.2f}" if isinstance(r[c], float) else f"{str(r[c]):>26}" for c in cols))
        lat = {r["agent"]: r["latency_ms_median"] for r in res}
        for fast in ("async", "small-only"):
            if lat.get(fast) and lat.get("base"):
                print(f"{fast}/base latency (medians): {lat[fast] / lat['base']:.2f}")
    else:
        for k, v in res.items():
            print(f"{k:>28}: {v}")
    return 0


# --- training and the whole pipeline ----------------------------------------------------------------

def cmd_train(a) -> int:
    from eta_bench.train import train

    if a.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is available here")
    data = [d for d in a.data.split(",") if d]
    for d in data or [a.data]:
        if not os.path.isdir(d):
            raise UsageError(f"demonstrations not found: {d} (make them with eta-bench collect)")
    path = train(a.agent, data[0] if len(data) == 1 else data, epochs=a.epochs, device=a.device, out_dir=a.out, seed=a.seed,
                 max_minutes=a.max_minutes, progress=not a.quiet)
    print(f"checkpoint: {path}")
    return 0


def cmd_reproduce(a) -> int:
    from eta_bench.reproduce import ReproduceConfig, reproduce

    path = reproduce(ReproduceConfig(out=a.out, data=a.data, workers=a.workers, seeds=a.seeds,
                                     device=a.device, retrain=a.retrain, routes_per_type=a.routes_per_type,
                                     train_suite=a.train_suite, dart_every=a.dart_every, eval_suite=a.eval_suite,
                                     agents_dir=a.agents_dir, epochs=a.epochs,
                                     max_minutes=a.max_minutes))
    print(f"leaderboards: {path}")
    return 0


# --- parser -----------------------------------------------------------------------------------------

def _results_arguments(p: argparse.ArgumentParser) -> None:
    """What `leaderboard` and `report` both read: results and how to group and score them."""
    p.add_argument("results", nargs="+", help="results.json files or folders holding them")
    p.add_argument("--n-routes", type=int, help="suite size for files that do not say it")
    p.add_argument("--comfort", choices=("b2d", "physical"), default="b2d")
    p.add_argument("--mixed-versions", action="store_true",
                   help="allow rows of different world versions in one table, each marked")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eta-bench", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("scenarios", help="list scenario types, or a suite's routes")
    s.add_argument("--suite", help="suite name (scenarios/<name>.toml) or path")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.add_argument("--preview", metavar="TYPE", help="picture of a route of this type's first frames")
    s.add_argument("--out", help="PNG file for --preview, suite file for --fresh")
    s.add_argument("--seconds", type=float, default=3.0, help="span of the preview [s]")
    s.add_argument("--fresh", type=int, metavar="PER_TYPE",
                   help="write a suite of PER_TYPE new routes per type to --out (route seeds "
                        "disjoint from the committed suites)")
    s.add_argument("--seed", type=int, default=0, help="draw of --fresh [default 0]")
    s.set_defaults(fn=cmd_scenarios)

    r = sub.add_parser("run", help="run an agent on a suite")
    r.add_argument("--agent", required=True, help="built-in agent name or path of an agent .py file")
    r.add_argument("--suite", default="bench2drive220", help="suite name or path")
    r.add_argument("--routes", help="comma-separated route ids (default: all)")
    r.add_argument("--seeds", type=int, default=1, help="repetitions per route [default 1]")
    r.add_argument("--workers", type=int, default=1, help="parallel processes [default 1]")
    r.add_argument("--out", help="output folder [default runs/<agent>_<suite>]")
    r.add_argument("--resume", action="store_true", help="continue the run in --out")
    r.add_argument("--video", action="store_true", help="write an MP4 per route")
    r.add_argument("--backend", choices=("local", "ray"), default="local")
    r.add_argument("--latency", default="off", help="off | measured | MS: controls take effect after it")
    r.add_argument("--route-timeout", type=float, default=600.0, help="wall-clock limit per route [s]")
    r.add_argument("--batch", type=int, default=None,
                   help="routes each worker drives in lockstep, one agent call per tick "
                        "[default: the agent's own, 1 with --latency measured]")
    r.add_argument("--comfort", choices=("b2d", "physical"), default="b2d")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(fn=cmd_run)

    lb = sub.add_parser("leaderboard", help="tables from results files or run folders")
    lb.add_argument("--format", choices=("md", "csv", "latex", "json"), default="md")
    lb.add_argument("--plot", help="PNG of DS against latency")
    _results_arguments(lb)
    lb.set_defaults(fn=cmd_leaderboard)

    fl = sub.add_parser("failures", help="a run's failed routes by scenario type and cause")
    fl.add_argument("results", nargs="+", help="results.json files or run folders (their records together)")
    fl.set_defaults(fn=cmd_failures)

    cp = sub.add_parser("compare", help="two runs route by route: DS and SR difference, paired bootstrap 95 % interval")
    cp.add_argument("a", help="results.json or run folder")
    cp.add_argument("b", help="results.json or run folder")
    cp.add_argument("--resamples", type=int, default=10_000)
    cp.add_argument("--seed", type=int, default=0)
    cp.add_argument("--json", action="store_true")
    cp.set_defaults(fn=cmd_compare)

    rep = sub.add_parser("report", help="a static results site: leaderboard, runs, routes, comparisons")
    rep.add_argument("--out", required=True, help="folder to write the site into (index.html)")
    rep.add_argument("--serve", type=int, metavar="PORT", help="then serve it on localhost:PORT")
    _results_arguments(rep)
    rep.set_defaults(fn=cmd_report)

    c = sub.add_parser("check", help="regression check of DS and ability scores against a baseline")
    c.add_argument("--results", required=True, help="results.json or run folder")
    c.add_argument("--baseline", help="baseline JSON (results/baseline/...)")
    c.add_argument("--same-as", metavar="RESULTS",
                   help="instead: check that every route both runs hold was driven the same "
                        "(status, scores, infractions, route figures; not timings)")
    c.add_argument("--write-baseline", action="store_true", help="write the baseline from --results")
    c.add_argument("--comfort", choices=("b2d", "physical"), default="b2d")
    c.set_defaults(fn=cmd_check)

    co = sub.add_parser("collect", help="drive the expert over a suite and store demonstrations")
    co.add_argument("--suite", default="train")
    co.add_argument("--out", required=True, help="dataset folder")
    co.add_argument("--workers", type=int, default=1)
    co.add_argument("--resume", action="store_true")
    co.add_argument("--agent", default="expert")
    co.add_argument("--routes", help="comma-separated route ids (default: all)")
    co.add_argument("--quiet", action="store_true")
    co.set_defaults(fn=cmd_collect)

    ss = sub.add_parser("show-sample", help="picture of a sample: frame, path, waypoints and mask")
    ss.add_argument("data", help="dataset folder")
    ss.add_argument("index", type=int)
    ss.add_argument("--out", required=True, help="PNG file")
    ss.set_defaults(fn=cmd_show_sample)

    t = sub.add_parser("train", help="train an agent variant on demonstrations")
    t.add_argument("--agent", required=True, help="variant name (agents/<name>.toml), or 'encoder' "
                                                  "to pre-train the shared large encoder")
    t.add_argument("--data", default="data/train",
                   help="demonstrations folder, or comma-separated folders trained on as one")
    t.add_argument("--epochs", type=int, help="override the config's epochs")
    t.add_argument("--max-minutes", type=float, help="wall-clock cap of the run")
    t.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", default="agents", help="checkpoint folder")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=cmd_train)

    rp = sub.add_parser("reproduce", help="collection, training, evaluation and leaderboards, resumable")
    rp.add_argument("--out", default="runs/reproduce")
    rp.add_argument("--data", default="data/train")
    rp.add_argument("--workers", type=int, default=2)
    rp.add_argument("--seeds", type=int, default=3)
    rp.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    rp.add_argument("--retrain", action="store_true", help="train even where a checkpoint exists")
    rp.add_argument("--routes-per-type", type=int, default=6,
                    help="demonstrations from the train routes with index < N per type (0: all)")
    rp.add_argument("--dart-every", type=int, default=2,
                    help="expert-dart recoveries on every n-th demonstration route (0: none)")
    rp.add_argument("--train-suite", default="train", help="suite the demonstrations come from")
    rp.add_argument("--eval-suite", default="bench2drive220", help="suite every agent is evaluated on")
    rp.add_argument("--agents-dir", help="checkpoint folder, trained into and evaluated from "
                    "(default: agents/; checkpoints there are reused unless --retrain)")
    rp.add_argument("--epochs", type=int, help="epochs of every training stage (default: each config's)")
    rp.add_argument("--max-minutes", type=float,
                    help="wall-clock cap of every training stage (default: each config's)")
    rp.set_defaults(fn=cmd_reproduce)

    b = sub.add_parser("bench", help="speed benchmarks that print figures")
    b.add_argument("what", choices=("sim", "agents", "runs"))
    b.add_argument("--json", action="store_true")
    b.add_argument("--ticks", type=int, default=None, help="ticks per measurement")
    b.add_argument("--hz", type=float, default=20.0,
                   help="agents: frames per second fed to each agent (20: the camera's rate; 0: back to back)")
    b.add_argument("--agents", default=None, help="agents: comma-separated variants (default: all)")
    b.add_argument("--suite", default="mini", help="runs: the suite driven")
    b.add_argument("--workers", type=int, default=2, help="runs: worker processes")
    b.add_argument("--batch", type=int, default=4, help="runs: --batch of the batched runs")
    b.add_argument("--routes", type=int, default=None, help="runs: the suite's first N routes only")
    b.set_defaults(fn=cmd_bench)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except _user_errors() as exc:
        print(f"eta-bench {args.cmd}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
