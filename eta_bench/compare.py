"""Two runs of one suite, route by route: the difference in Driving Score and success rate with
a 95 % interval from a paired bootstrap over routes (`eta-bench compare RUN_A RUN_B`).

Routes are paired by route id and repetition; only routes both runs hold count. Each resample
draws as many pairs as there are, with replacement, and takes the mean of the per-route
differences (DS: composed score; success: Bench2Drive's success, 0 or 100). The interval is the
2.5th to 97.5th percentile of those means; a difference whose interval excludes 0 is called
beyond noise of the route sample (it says nothing of the training seed's spread).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from eta_bench.metrics.route import is_success
from eta_bench.metrics.suite import parse_route_id, record_route


def _key(record: Mapping) -> tuple[str, int]:
    return record_route(record), parse_route_id(str(record.get("route_id", "")))[1]


def paired(records_a: Sequence[Mapping], records_b: Sequence[Mapping]) -> tuple[np.ndarray, np.ndarray]:
    """(DS, success) arrays of shape (pairs, 2) over the routes both runs hold, in key order."""
    a = {_key(r): r for r in records_a}
    b = {_key(r): r for r in records_b}
    keys = sorted(set(a) & set(b))
    ds = np.array([[float(a[k]["scores"]["score_composed"]), float(b[k]["scores"]["score_composed"])]
                   for k in keys]).reshape(-1, 2)
    sr = np.array([[100.0 * is_success(a[k]), 100.0 * is_success(b[k])] for k in keys]).reshape(-1, 2)
    return ds, sr


def bootstrap_difference(pairs: np.ndarray, resamples: int = 10_000, seed: int = 0) -> dict:
    """Mean of a, of b, of a - b and the 95 % percentile interval of the mean difference."""
    if len(pairs) == 0:
        raise ValueError("no route in common")
    d = pairs[:, 0] - pairs[:, 1]
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(int(resamples), len(d)))].mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"a": float(pairs[:, 0].mean()), "b": float(pairs[:, 1].mean()), "diff": float(d.mean()),
            "low": float(lo), "high": float(hi), "routes": int(len(d)),
            "beyond_noise": bool(lo > 0 or hi < 0)}


def compare(records_a, records_b, resamples: int = 10_000, seed: int = 0) -> dict:
    ds, sr = paired(records_a, records_b)
    return {"ds": bootstrap_difference(ds, resamples, seed), "sr": bootstrap_difference(sr, resamples, seed)}


def format_comparison(name_a: str, name_b: str, result: Mapping) -> str:
    lines = [f"{name_a} vs {name_b}: {result['ds']['routes']} routes in common, paired bootstrap, 95 % interval"]
    for k, label in (("ds", "DS"), ("sr", "SR (%)")):
        r = result[k]
        verdict = "beyond noise" if r["beyond_noise"] else "within noise"
        lines.append(f"{label}: {r['a']:.2f} vs {r['b']:.2f}, difference {r['diff']:+.2f} "
                     f"[{r['low']:+.2f}, {r['high']:+.2f}] ({verdict})")
    return "\n".join(lines)
