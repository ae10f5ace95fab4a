"""Regression check against a stored baseline: DS and ability scores with statistical tolerances."""
from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path

from scipy import stats

import eta_bench
from eta_bench.leaderboard import group_scores, load_groups
from eta_bench.metrics import tables as T
from eta_bench.results import atomic_write_json

BASELINE_FORMAT = "eta-bench-baseline/1"
DEFAULT_BASELINE = Path("results/baseline/baseline.json")
CONFIDENCE = 0.95  # two-sided level of every tolerance interval
_Z = float(stats.norm.ppf(0.5 + CONFIDENCE / 2))  # 1.96


class BaselineError(ValueError):
    """A baseline file that cannot be read or has the wrong structure."""


# --- summaries (the baseline's entries, and the current run in the same shape) ---------------


def summarize(results, n_routes: int | None = None, comfort_mode: str = "b2d") -> list[dict]:
    """One entry per (agent, suite) of results files or folders, in the baseline's shape.

    Entry: agent, suite, n_routes, seeds [labels], driving_score {per_seed [DS], route_std
    [sample std of the N per-route DS of each seed], mean, std}, success_rate {per_seed, mean},
    abilities {name: {k, n, per_seed [[k, n]], score %}} with k/n pooled over seeds (k counts
    Traffic_Signs junction credits too).
    """
    entries = []
    for g in load_groups(results, n_routes=n_routes):
        scores = group_scores(g, comfort_mode)
        per_seed = [s.driving_score for s in scores.values()]
        abilities = {}
        for a in T.ABILITY_NAMES:
            counts = [list(s.ability_counts[a]) for s in scores.values()]
            k, n = sum(c[0] for c in counts), sum(c[1] for c in counts)
            abilities[a] = {"k": k, "n": n, "per_seed": counts,
                            "score": 100.0 * k / n if n else None}
        entries.append({
            "agent": g.agent,
            "suite": g.suite,
            "n_routes": g.n_routes,
            "seeds": list(scores),
            "driving_score": {
                "per_seed": per_seed,
                "route_std": [s.driving_score_std for s in scores.values()],
                "mean": sum(per_seed) / len(per_seed),
                "std": _std(per_seed),
            },
            "success_rate": {"per_seed": [s.success_rate for s in scores.values()],
                             "mean": sum(s.success_rate for s in scores.values()) / len(scores)},
            "abilities": abilities,
        })
    return entries


def _std(v: Sequence[float]) -> float:
    if len(v) < 2:
        return 0.0
    m = sum(v) / len(v)
    return math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))


def make_baseline(results, n_routes: int | None = None, comfort_mode: str = "b2d") -> dict:
    """A baseline document from results files or folders (e.g. results/<agent>/)."""
    return {
        "format": BASELINE_FORMAT,
        "version": eta_bench.__version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "confidence": CONFIDENCE,
        "comfort_mode": comfort_mode,
        "entries": summarize(results, n_routes=n_routes, comfort_mode=comfort_mode),
    }


def save_baseline(baseline: Mapping, path: str | os.PathLike = DEFAULT_BASELINE) -> Path:
    return atomic_write_json(path, baseline, indent=2)


def load_baseline(path: str | os.PathLike = DEFAULT_BASELINE) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError) as e:
        raise BaselineError(f"{path}: cannot read baseline ({e})") from None
    if not isinstance(data, dict) or data.get("format") != BASELINE_FORMAT \
            or not isinstance(data.get("entries"), list):
        raise BaselineError(f"{path}: not an eta-bench baseline (format {BASELINE_FORMAT})")
    return data


# --- tolerances -----------------------------------------------------------------------------


def wilson_interval(k: float, n: int, z: float = _Z) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (fractions 0..1)."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def ability_tolerance(k_base: int, n_base: int, k_now: int, n_now: int) -> float:
    """Largest drop [%-points] of an ability score that is still chance, at 95 %.

    Newcombe's hybrid score interval for a difference of two proportions (Newcombe 1998,
    method 10): the lower Wilson error of the baseline's k/n and the upper Wilson error of the
    current run's k/n, combined in quadrature. A drop beyond it means the interval for
    (baseline - now) excludes 0. It needs no magic number and stays sensible at 0 % and 100 %.
    """
    p_b, p_n = k_base / n_base, k_now / n_now
    lo_b, _ = wilson_interval(k_base, n_base)
    _, hi_n = wilson_interval(k_now, n_now)
    return 100.0 * math.sqrt((p_b - lo_b) ** 2 + (hi_n - p_n) ** 2)


def ds_tolerance(base: Mapping, now: Mapping) -> tuple[float, str]:
    """Largest DS drop that is still seed noise, at 95 %, and how it was obtained.

    With >= 2 baseline seeds: t interval for a difference of means, from the baseline's seed
    std s (assumed the same for the current run): t(0.975, S_b - 1) * s * sqrt(1/S_b + 1/S_now).
    With one baseline seed the seed spread is unknown, so the route-level standard error
    stands in: t(0.975, N - 1) * (route std / sqrt(N)) * sqrt(1 + 1/S_now).
    Where every baseline route scored the same (route std 0: an expert at 100 on every route),
    the sample shows no spread but does not prove there is none; the DS fraction p is then
    bounded as a proportion of N routes, by its lower Wilson error:
    100 * (p - wilson_lo(pN, N)) * sqrt(1 + 1/S_now) (44 routes at DS 100: 11.4 points).
    """
    ds_b = base["driving_score"]
    s_b, s_now = len(ds_b["per_seed"]), max(len(now["driving_score"]["per_seed"]), 1)
    q = 0.5 + CONFIDENCE / 2
    if s_b >= 2:
        t = float(stats.t.ppf(q, s_b - 1))
        return t * ds_b["std"] * math.sqrt(1 / s_b + 1 / s_now), f"t({s_b - 1}) seed std"
    n = int(base["n_routes"])
    if n > 0 and ds_b["route_std"][0] == 0.0:
        p = min(max(ds_b["mean"] / 100.0, 0.0), 1.0)
        lo, _ = wilson_interval(p * n, n)
        return 100.0 * (p - lo) * math.sqrt(1 + 1 / s_now), "Wilson, no route spread"
    se = ds_b["route_std"][0] / math.sqrt(n) if n > 0 else 0.0
    t = float(stats.t.ppf(q, n - 1)) if n > 1 else _Z
    return t * se * math.sqrt(1 + 1 / s_now), f"t({n - 1}) route SE"


# --- the check ------------------------------------------------------------------------------


def _row(entry: Mapping, metric: str, base, now, tol, method: str, verdict: str | None = None):
    drop = None if base is None or now is None else base - now
    if verdict is None:
        verdict = "pass" if drop <= tol + 1e-9 else "FAIL"  # 1e-9: float noise in equal runs
    return {"agent": entry["agent"], "suite": entry["suite"], "metric": metric,
            "baseline": base, "now": now, "drop": drop, "tolerance": tol,
            "method": method, "verdict": verdict}


def check(results, baseline, n_routes: int | None = None) -> tuple[bool, list[dict]]:
    """Compare current results with a baseline; ok is False on any FAIL or MISSING row.

    `results`: results files/folders, or summarize()'s entries. `baseline`: a baseline
    document or its path. A row per (agent, suite) and metric: DS, then each ability with
    baseline routes; it fails when the metric fell below the baseline by more than its
    tolerance (improvements always pass).
    """
    if isinstance(baseline, (str, os.PathLike)):
        baseline = load_baseline(baseline)
    mode = baseline.get("comfort_mode", "b2d")
    if isinstance(results, Sequence) and results and isinstance(results[0], Mapping):
        current = list(results)
    else:
        current = summarize(results, n_routes=n_routes, comfort_mode=mode)
    by_key = {(e["agent"], e["suite"]): e for e in current}

    rows = []
    for base in baseline["entries"]:
        now = by_key.get((base["agent"], base["suite"]))
        if now is None:
            rows.append(_row(base, "run", None, None, None, "no results", "MISSING"))
            continue
        tol, method = ds_tolerance(base, now)
        rows.append(_row(base, "driving_score", base["driving_score"]["mean"],
                         now["driving_score"]["mean"], tol, method))
        for a in T.ABILITY_NAMES:
            b, c = base["abilities"][a], now["abilities"][a]
            if not b["n"]:
                continue
            if not c["n"]:
                rows.append(_row(base, a, b["score"], None, None, "no routes now", "MISSING"))
                continue
            rows.append(_row(base, a, b["score"], c["score"],
                             ability_tolerance(b["k"], b["n"], c["k"], c["n"]),
                             f"Newcombe-Wilson {b['k']}/{b['n']} vs {c['k']}/{c['n']}"))
    ok = all(r["verdict"] == "pass" for r in rows)
    return ok, rows


def format_check_table(rows: Sequence[Mapping]) -> str:
    """Plain-text table: agent/suite, metric, baseline, now, drop, tolerance, verdict."""
    def fmt(v) -> str:
        return "-" if v is None else f"{v:.2f}"

    head = ["agent", "suite", "metric", "baseline", "now", "drop", "tolerance", "method",
            "verdict"]
    body = [[r["agent"], r["suite"], r["metric"], fmt(r["baseline"]), fmt(r["now"]),
             fmt(r["drop"]), fmt(r["tolerance"]), r["method"], r["verdict"]] for r in rows]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]

    def line(cells) -> str:
        return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()

    return "\n".join([line(head), line(["-" * w for w in widths]), *map(line, body)]) + "\n"
