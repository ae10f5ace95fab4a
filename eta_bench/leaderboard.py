"""Leaderboard tables (DS, SR, efficiency, comfort, latency, abilities) from results files."""
from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from eta_bench.metrics import tables as T
from eta_bench.metrics.comfort import comfort as comfort_score
from eta_bench.metrics.route import is_success
from eta_bench.metrics.suite import (
    SuiteScore, aggregate_seeds, parse_route_id, record_route, record_scenario_type,
    suite_scores,
)
from eta_bench.results import (METRIC_INFO_NAME, ResultsError, load_results,
                               record_world_version, seed_files)

B2D_SUITE = "bench2drive220"  # suite name given to Bench2Drive's own result files
# File names that say nothing about the agent: such a file is named after its folder.
_GENERIC_STEMS = {"merged", "results", "simulation_results", "result", "eval", "checkpoint"}
ABILITY_COLUMNS = (*T.ABILITY_NAMES, "mean")


@dataclass
class RunGroup:
    """All runs of one agent on one suite: seed label -> route -> record."""

    agent: str
    suite: str
    n_routes: int
    source: str  # "eta_bench" (our files) or "bench2drive" (Bench2Drive's own files)
    world_version: int | None = None  # ours: the world the records were driven in; CARLA: None
    seeds: dict = field(default_factory=dict)  # seed label -> {route id: record}
    # seed label -> {route id: {"b2d": 0..1, "physical": 0..1}}, rescored from metric_info.json
    comfort: dict = field(default_factory=dict)
    files: list = field(default_factory=list)


# --- loading --------------------------------------------------------------------------------


def _expand(paths) -> list[tuple[Path, bool]]:
    """Files to read, each with whether it was named explicitly (a folder gives its
    seed_<k>/results.json and its *.json)."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    out = []
    for p in map(Path, paths):
        if p.is_dir():  # a run folder: its seeds' files, and *.json beside them (one-file runs)
            out += [(f, False) for f in seed_files(p)]
            out += [(f, False) for f in sorted(p.glob("*.json"))]
        else:
            out.append((p, True))
    return out


def _is_results_json(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError):
        return True  # let load_results report it
    return isinstance(data, dict) and "_checkpoint" in data


def _rescore_comfort(record: Mapping, metric_dir: Path) -> dict | None:
    """Comfort in both modes from <metric_dir>/<save_name>/metric_info.json, if it is there."""
    name = record.get("save_name")
    if not name:
        return None
    path = metric_dir / name / METRIC_INFO_NAME
    if not path.is_file():
        return None
    try:
        with open(path, encoding="utf-8") as f:
            info = json.load(f)
    except (OSError, ValueError) as e:
        raise ResultsError(f"{path}: cannot read metric info ({e})") from None
    out = {}
    for mode in T.COMFORT_MODES:
        v = comfort_score(info, mode=mode) if info else float("nan")
        out[mode] = None if math.isnan(v) else v
    return out


def _default_agent(path: Path) -> str:
    return path.parent.name if path.stem in _GENERIC_STEMS and path.parent.name else path.stem


def load_groups(paths, n_routes: int | None = None, agents: Mapping[str, str] | None = None,
                metric_dir: str | os.PathLike | None = None) -> list[RunGroup]:
    """Read results files (ours and Bench2Drive's own) and group them by agent and suite.

    Seeds of one agent are the seeds recorded in our files, and the separate files (and
    repetitions) of Bench2Drive's files. `n_routes` overrides the suite's route count (ours:
    stored in the file; Bench2Drive's: 220). `agents`: file path -> agent name for
    Bench2Drive's files (default: the file's stem, or its folder's name for generic names such
    as merged.json). `metric_dir`: where Bench2Drive's
    <save_name>/metric_info.json folders are (default: beside each results file).
    """
    groups: dict[tuple[str, str], RunGroup] = {}
    agents = {str(Path(k)): v for k, v in (agents or {}).items()}
    for path, explicit in _expand(paths):
        if not explicit and not _is_results_json(path):
            continue  # other JSON in a results folder (configs, baselines)
        data = load_results(path)
        meta = data.get("eta_bench")
        records = data["_checkpoint"]["records"]
        if isinstance(meta, Mapping):
            source = "eta_bench"
            suite = str(meta.get("suite") or "unknown")
            # The suite's route count; a file that lacks it is scored on its own routes.
            n = int(n_routes or meta.get("n_routes") or 0) or len({record_route(r)
                                                                   for r in records})
            by_seed: dict[tuple[str, str, int | None], list] = {}
            for r in records:
                eta = r.get("eta_bench") or {}
                agent = str(eta.get("agent") or meta.get("agent") or path.stem)
                mode = (eta.get("latency") or {}).get("mode")
                if mode not in (None, "off"):
                    # A latency-aware run is another row than the Bench2Drive-protocol one.
                    agent = f"{agent} (latency {mode})"
                # A seed is one repetition of one run: runs in separate files are separate
                # seeds; the env seed itself differs per route and cannot label a repetition.
                rep = eta.get("seed_index", parse_route_id(r["route_id"])[1])
                seed = f"{path}#rep{rep}"
                by_seed.setdefault((agent, seed, record_world_version(r)), []).append(r)
            if not records:
                by_seed[(str(meta.get("agent") or path.stem), "0",
                         int(meta.get("world_version", 1)))] = []
        else:
            source = "bench2drive"
            suite = B2D_SUITE
            n = int(n_routes or T.B2D_N_ROUTES)
            agent = agents.get(str(path), _default_agent(path))
            by_seed = {}
            for r in records:
                rep = parse_route_id(r["route_id"])[1]
                by_seed.setdefault((agent, f"{path}#rep{rep}", None), []).append(r)
            if not records:
                by_seed[(agent, f"{path}#rep0", None)] = []
        mdir = Path(metric_dir) if metric_dir is not None else path.parent
        for (agent, seed, world), recs in by_seed.items():
            g = groups.setdefault((agent, suite, world), RunGroup(agent, suite, n, source, world))
            if g.n_routes != n:
                raise ValueError(f"{path}: {agent} on {suite} has {n} routes here but "
                                 f"{g.n_routes} in {g.files}")
            if str(path) not in g.files:
                g.files.append(str(path))
            runs = g.seeds.setdefault(seed, {})
            for r in recs:
                runs[record_route(r)] = r  # a later file's record of a route replaces it
                if source == "bench2drive":
                    c = _rescore_comfort(r, mdir)
                    if c is not None:
                        g.comfort.setdefault(seed, {})[record_route(r)] = c
    return list(groups.values())


def group_scores(group: RunGroup, comfort_mode: str = "b2d") -> dict[str, SuiteScore]:
    """Seed label -> suite aggregate of that seed's records."""
    out = {}
    for seed, runs in group.seeds.items():
        rescored = group.comfort.get(seed)
        override = {k: v[comfort_mode] for k, v in rescored.items()} if rescored else None
        out[seed] = suite_scores(list(runs.values()), group.n_routes, comfort_mode,
                                 comfort=override)
    return out


def _mean_or_none(values):
    v = [x for x in values if x is not None]
    return sum(v) / len(v) if v else None


class MixedWorldsError(ResultsError):
    """Rows of different world versions asked for in one table."""


def load_rows(paths, n_routes: int | None = None, comfort_mode: str = "b2d",
              agents: Mapping[str, str] | None = None,
              metric_dir: str | os.PathLike | None = None,
              mixed_versions: bool = False) -> list[dict]:
    """Leaderboard rows, one per (agent, suite, world version), mean over seeds with the std
    beside.

    Rows of different world versions are not comparable: MixedWorldsError unless
    `mixed_versions`, and then each row's agent is marked with its world ("expert [world 1]").
    Bench2Drive's own files (CARLA) have no world version and go with any.

    Row: agent, suite, n_routes, seeds (count), seed_ids, driving_score, success_rate,
    efficiency, comfort (all in %, 0..100; efficiency may exceed 100), comfort_mode,
    latency_ms, large_fps (f_large throughput), latency_mode, abilities {Merging, Overtaking, Emergency_Brake, Give_Way,
    Traffic_Signs, mean}, route_completion, infraction_penalty, std {same keys},
    missing_records (summed over seeds), missing_per_seed, source, world_version. Missing
    records are also warned about: they count as DS 0 and failures.
    """
    rows = []
    groups = load_groups(paths, n_routes=n_routes, agents=agents, metric_dir=metric_dir)
    worlds = sorted({g.world_version for g in groups if g.world_version is not None})
    if len(worlds) > 1 and not mixed_versions:
        which = "; ".join(f"world {v}: " + ", ".join(sorted({g.agent for g in groups
                                                            if g.world_version == v}))
                          for v in worlds)
        raise MixedWorldsError(f"results of different world versions in one table ({which}); "
                               "pass --mixed-versions to show them side by side, each marked")
    for g in groups:
        scores = group_scores(g, comfort_mode)
        agg = aggregate_seeds(list(scores.values()))
        missing = [s.n_missing for s in scores.values()]
        if any(missing):
            warnings.warn(
                f"{g.agent} on {g.suite}: {sum(missing)} route record(s) missing "
                f"({', '.join(f'{s}: {m}' for s, m in zip(scores, missing) if m)}) of "
                f"{g.n_routes} routes per seed; each counts as DS 0 and a failure",
                stacklevel=2)
        modes = {s.latency_mode for s in scores.values() if s.latency_mode}
        batched = any(((r.get("eta_bench") or {}).get("latency") or {}).get("timing") == "batched"
                      for runs in g.seeds.values() for r in runs.values())
        if batched:  # --batch > 1: a call's time served several routes, no agent's latency
            modes = {f"{m}, batched" for m in modes or {"off"}}
        rows.append({
            "agent": f"{g.agent} [world {g.world_version}]"
                     if len(worlds) > 1 and g.world_version is not None else g.agent,
            "suite": g.suite,
            "n_routes": g.n_routes,
            "seeds": len(scores),
            "seed_ids": list(scores),
            "driving_score": agg["driving_score"]["mean"],
            "success_rate": agg["success_rate"]["mean"],
            "efficiency": agg["efficiency"]["mean"],
            "comfort": agg["comfort"]["mean"],
            "comfort_mode": comfort_mode,
            "latency_ms": agg["latency_ms"]["mean"],
            "large_fps": agg["large_fps"]["mean"],
            "latency_mode": (modes.pop() if len(modes) == 1 else "mixed") if modes else None,
            "abilities": {a: agg["abilities"][a]["mean"] for a in ABILITY_COLUMNS},
            # Plain success per ability (no Traffic_Signs junction credit), mean over seeds.
            "ability_success": {a: _mean_or_none([(s.ability_success or {}).get(a)
                                                  for s in scores.values()])
                                for a in ABILITY_COLUMNS if a != "mean"},
            "route_completion": agg["route_completion"]["mean"],
            "infraction_penalty": agg["infraction_penalty"]["mean"],
            "std": {
                **{k: agg[k]["std"] for k in ("driving_score", "success_rate", "efficiency",
                                              "comfort", "latency_ms", "large_fps", "route_completion",
                                              "infraction_penalty")},
                "abilities": {a: agg["abilities"][a]["std"] for a in ABILITY_COLUMNS},
            },
            "missing_records": sum(missing),
            "missing_per_seed": missing,
            "source": g.source,
            "world_version": g.world_version,
        })
    return rows


# --- Bench2Drive's own suite-level tools, reproduced independently ---------------------------


def _records_of(results) -> list[dict]:
    """Records of one results document, several, or paths to them."""
    if isinstance(results, (str, os.PathLike)):
        results = [results]
    if isinstance(results, Mapping):
        results = [results]
    out = []
    for item in results:
        data = load_results(item) if isinstance(item, (str, os.PathLike)) else item
        out += data["_checkpoint"]["records"]
    return out


def b2d_merge_scores(results_json, n_routes: int = T.B2D_N_ROUTES) -> dict:
    """What Bench2Drive's merge_route_json.py reports, computed its way.

    Sum of score_composed / n_routes; success = status Completed or Perfect and every
    infraction list empty except min_speed_infractions, counted / n_routes (a fraction).
    """
    records = _records_of(results_json)
    ds = [r["scores"]["score_composed"] for r in records]
    success = 0
    for r in records:
        if r["status"] in ("Completed", "Perfect"):
            if all(not v or k == "min_speed_infractions" for k, v in r["infractions"].items()):
                success += 1
    return {"driving score": sum(ds) / n_routes, "success rate": success / n_routes,
            "eval num": len(ds)}


def b2d_ability_scores(results_json,
                       junction_fractions: Mapping[str, float] | None = None) -> dict:
    """What Bench2Drive's ability_benchmark.py reports (fractions 0..1), quirks included.

    Its type lists misspell four names (those types count for no ability), and a
    Traffic_Signs route enters that ability twice: once as success / failure and once as
    "passed the first junction + 8 m without red-light or stop infraction". The junction
    fraction of a route comes from `junction_fractions` (route id -> fraction of the route),
    else from the record's junction_progress and route length; routes without either give
    no junction credit (the script needs the CARLA map). Abilities without routes: None.
    """
    stat = {a: [0, 0] for a in T.B2D_SCRIPT_ABILITIES}
    for r in _records_of(results_json):
        stype = record_scenario_type(r)
        ok = is_success(r)
        for a, types in T.B2D_SCRIPT_ABILITIES.items():
            if stype in types:
                stat[a][0] += int(ok)
                stat[a][1] += 1
        if stype in T.B2D_SCRIPT_ABILITIES["Traffic_Signs"]:
            route = record_route(r)
            eta = r.get("eta_bench") or {}
            if junction_fractions is not None and route in junction_fractions:
                jf = float(junction_fractions[route])
            elif eta.get("junction_progress") is not None and eta.get("route_length"):
                jf = (eta["junction_progress"] + T.TS_JUNCTION_MARGIN) / eta["route_length"]
            else:
                jf = math.inf
            infr = r["infractions"]
            passed = r["scores"]["score_route"] / 100.0 > jf
            stat["Traffic_Signs"][0] += int(passed and not infr.get("stop_infraction")
                                            and not infr.get("red_light"))
            stat["Traffic_Signs"][1] += 1
    res = {a: (k / n if n else None) for a, (k, n) in stat.items()}
    vals = [v for v in res.values() if v is not None]
    res["mean"] = sum(vals) / 5 if len(vals) == 5 else None
    return res


# --- tables ---------------------------------------------------------------------------------

_MAIN = (("driving_score", "DS"), ("success_rate", "SR (%)"), ("efficiency", "Efficiency"),
         ("comfort", "Comfort"), ("latency_ms", "Latency (ms)"), ("large_fps", "f_large (frames/s)"))
_ABILITY_TITLES = {"Merging": "Merging", "Overtaking": "Overtaking",
                   "Emergency_Brake": "E. Brake", "Give_Way": "Give Way",
                   "Traffic_Signs": "T. Sign", "mean": "Mean"}


def _cell(mean, std, seeds: int, pm: str, none: str) -> str:
    if mean is None:
        return none
    if seeds > 1 and std is not None:
        return f"{mean:.2f}{pm}{std:.2f}"
    return f"{mean:.2f}"


def _table_cells(rows: Sequence[Mapping], pm: str, none: str):
    head_main = ["Agent", "Suite", "Seeds", *[t for _, t in _MAIN], "Comfort mode", "Latency mode"]
    main = []
    for r in rows:
        n = r["seeds"]
        main.append([r["agent"], r["suite"], str(n),
                     *[_cell(r[k], r["std"][k], n, pm, none) for k, _ in _MAIN],
                     r["comfort_mode"] or none, r.get("latency_mode") or none])
    head_ab = ["Agent", "Suite", *[_ABILITY_TITLES[a] for a in ABILITY_COLUMNS]]
    ab = [[r["agent"], r["suite"],
           *[_cell(r["abilities"][a], r["std"]["abilities"][a], r["seeds"], pm, none)
             for a in ABILITY_COLUMNS]] for r in rows]
    return head_main, main, head_ab, ab


def _notes(rows: Sequence[Mapping]) -> list[str]:
    return [f"{r['agent']} on {r['suite']}: {r['missing_records']} route record(s) missing of "
            f"{r['n_routes']} x {r['seeds']} seed(s), counted as DS 0 and failures"
            for r in rows if r.get("missing_records")]


def _md(head, body) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def _latex(head, body, caption: str) -> str:
    def esc(s: str) -> str:
        return s.replace("_", r"\_").replace("%", r"\%")

    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{caption}}}",
             r"\begin{tabular}{" + "l" * 2 + "r" * (len(head) - 2) + "}", r"\toprule",
             " & ".join(esc(h) for h in head) + r" \\", r"\midrule"]
    lines += [" & ".join(esc(c) for c in row) + r" \\" for row in body]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines)


def format_table(rows: Sequence[Mapping], fmt: str = "md") -> str:
    """The two tables of the ETA paper: main (DS, SR, efficiency, comfort, latency, with the
    comfort and latency modes) and per ability; mean +- std over seeds where seeds > 1.

    fmt: "md", "csv" (two sections separated by a blank line, std in its own columns),
    "latex" (booktabs) or "json" (the rows themselves).
    """
    if fmt == "json":
        return json.dumps(list(rows), indent=2)
    if fmt == "md":
        hm, m, ha, a = _table_cells(rows, " ± ", "-")
        out = ["**Driving performance**", "", _md(hm, m), "", "**Ability (%)**", "", _md(ha, a)]
        notes = _notes(rows)
        if notes:
            out += [""] + [f"> Warning: {n}" for n in notes]
        return "\n".join(out) + "\n"
    if fmt == "latex":
        hm, m, ha, a = _table_cells(rows, r" $\pm$ ", "--")
        return "\n\n".join([_latex(hm, m, "Closed-loop driving performance"),
                            _latex(ha, a, "Ability success rate (\\%)")]) + "\n"
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["agent", "suite", "seeds", *[x for k, _ in _MAIN for x in (k, f"{k}_std")],
                    "comfort_mode", "latency_mode", "missing_records"])
        for r in rows:
            w.writerow([r["agent"], r["suite"], r["seeds"],
                        *[x for k, _ in _MAIN for x in (_num(r[k]), _num(r["std"][k]))],
                        r["comfort_mode"], r.get("latency_mode") or "", r["missing_records"]])
        w.writerow([])
        w.writerow(["agent", "suite", *[x for a in ABILITY_COLUMNS for x in (a, f"{a}_std")]])
        for r in rows:
            w.writerow([r["agent"], r["suite"],
                        *[x for a in ABILITY_COLUMNS for x in
                          (_num(r["abilities"][a]), _num(r["std"]["abilities"][a]))]])
        return buf.getvalue()
    raise ValueError(f"fmt must be md, csv, latex or json, not {fmt!r}")


def _num(v) -> str:
    return "" if v is None else f"{v:.4f}"


def plot_ds_vs_latency(rows: Sequence[Mapping], path: str | os.PathLike) -> Path:
    """PNG scatter of DS against latency (ms), error bars = std over seeds, one point per row."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.6), dpi=150)
    FigureCanvasAgg(fig)  # Agg canvas without pyplot: no global backend switch
    ax = fig.add_subplot(1, 1, 1)
    pts = [r for r in rows
           if r.get("latency_ms") is not None and r.get("driving_score") is not None]
    for i, r in enumerate(pts):  # a legend, not labels by the points: close points stay legible
        ax.errorbar(r["latency_ms"], r["driving_score"], xerr=r["std"].get("latency_ms") or 0.0,
                    yerr=r["std"].get("driving_score") or 0.0, fmt="osD^v"[i // 10 % 5],
                    capsize=3, label=r["agent"])
    if pts:
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    else:
        ax.text(0.5, 0.5, "no rows with latency", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel("Latency [ms]")
    ax.set_ylabel("Driving score")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
