"""Suite-level Bench2Drive aggregates (DS, SR, abilities, efficiency, comfort) from records."""
from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from eta_bench.metrics import tables as T
from eta_bench.metrics.route import efficiency_value, is_success

_ROUTE_ID = re.compile(r"^RouteScenario_(?P<route>.+)_rep(?P<rep>\d+)$")
_EFF_NUMBER = re.compile(T.EFFICIENCY_REGEX)


# --- reading one record (ours or Bench2Drive's own) -------------------------------------------


def _eta(record: Mapping) -> Mapping:
    return record.get("eta_bench") or {}


def parse_route_id(route_id: str) -> tuple[str, int]:
    """'RouteScenario_<id>_rep<k>' -> (id, k); a bare id gives (id, 0)."""
    m = _ROUTE_ID.match(route_id)
    return (m["route"], int(m["rep"])) if m else (route_id, 0)


def record_route(record: Mapping) -> str:
    """Our route id of a record (without the CARLA prefix and repetition)."""
    return str(_eta(record).get("route") or parse_route_id(record["route_id"])[0])


def record_scenario_type(record: Mapping) -> str:
    """Scenario type: ours stored, else CARLA's scenario_name `<Type>_<n>` minus `_<n>`."""
    st = _eta(record).get("scenario_type")
    if st:
        return st
    name = str(record.get("scenario_name") or "")
    head, _, tail = name.rpartition("_")
    return head if head and tail.isdigit() else name


def record_checkpoints(record: Mapping) -> list[float]:
    """Efficiency checkpoint values [%]: our numbers, else parsed from Bench2Drive's strings."""
    cps = _eta(record).get("efficiency_checkpoints")
    if cps is not None:
        return [float(v) for v in cps]
    out = []
    for s in record.get("infractions", {}).get("min_speed_infractions", []):
        m = _EFF_NUMBER.search(s)  # the same regular expression as Bench2Drive's tool
        if m:
            out.append(float(m.group().rstrip("%")))
    return out


def record_comfort(record: Mapping, mode: str) -> float | None:
    """Comfort 0..1 in `mode` if the record stores it."""
    v = _eta(record).get(f"comfort_{mode}")
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def record_route_length(record: Mapping) -> float:
    """[m] ours stored, else the leaderboard's meta.route_length."""
    v = _eta(record).get("route_length", record.get("route_length"))
    if v is None:
        v = record.get("meta", {}).get("route_length", 0.0)
    return float(v or 0.0)


def record_outside_route_m(record: Mapping) -> float:
    """[m] of route driven outside the lanes; parsed like the leaderboard when not stored."""
    v = _eta(record).get("outside_route_m")
    if v is not None:
        return float(v)
    msgs = record.get("infractions", {}).get("outside_route_lanes", [])
    # Word 8 of "Agent went outside its route lanes for about {m} meters (...)": the
    # leaderboard's own parse in compute_global_statistics.
    return float(msgs[0].split(" ")[8]) if msgs else 0.0


def traffic_signs_credit(record: Mapping) -> bool:
    """Traffic_Signs credit of a route: its RC passed the first junction + 8 m, with no
    red-light or stop-sign infraction (Bench2Drive's ability_benchmark rule).

    The junction position comes from the record's `junction_progress` [m] (ours; Bench2Drive's
    files lack it, since the script finds it on the CARLA map): without it, no credit.
    """
    jp = _eta(record).get("junction_progress", record.get("junction_progress"))
    length = record_route_length(record)
    if jp is None or length <= 0.0:
        return False
    infr = record.get("infractions", {})
    if infr.get("red_light") or infr.get("stop_infraction"):
        return False
    rc = float(record["scores"]["score_route"])
    return rc / 100.0 > (float(jp) + T.TS_JUNCTION_MARGIN) / length


def _latency(record: Mapping) -> tuple[float | None, str | None]:
    lat = _eta(record).get("latency") or {}
    ms = lat.get("mean_ms")
    return (None if ms is None else float(ms)), lat.get("mode")


def _large_fps(record: Mapping) -> float | None:
    fps = (_eta(record).get("latency") or {}).get("large_encoder_frames_per_s")
    return None if fps is None else float(fps)


# --- the suite aggregate --------------------------------------------------------------------


@dataclass(frozen=True)
class SuiteScore:
    """Aggregates of one seed's run over a suite of `n_routes` routes."""

    n_routes: int  # N, the suite's route count
    n_evaluated: int  # records present
    n_missing: int  # N - n_evaluated: each counts as DS 0 and a failure
    missing_routes: tuple[str, ...]  # known only when the suite's route ids are given
    driving_score: float  # DS 0..100, mean over N
    success_rate: float  # SR [%] successes / N
    route_completion: float  # RC 0..100, mean over N (missing = 0, as the leaderboard)
    infraction_penalty: float  # IP 0..1, mean over N (missing = 0, as the leaderboard)
    driving_score_std: float  # sample std (N - 1) over the N routes
    route_completion_std: float
    infraction_penalty_std: float
    n_success: int
    km_driven: float  # [km] sum of route_length x RC / 100
    infractions_per_km: dict  # key -> count / km (outside_route_lanes: see outside_route_km)
    outside_route_km: float  # [km] driven outside the route lanes (the leaderboard's value)
    efficiency: float | None  # [%] mean over routes with >= 1 checkpoint
    n_efficiency: int
    comfort: float | None  # [%] x100, mean over routes with a value
    comfort_mode: str
    n_comfort: int
    abilities: dict  # ability -> % (None when no evaluated route has its types); + "mean"
    ability_counts: dict  # ability -> [credited, evaluated]
    latency_ms: float | None  # [ms] mean over routes reporting it
    latency_mode: str | None  # how it was measured; "mixed" if routes disagree
    # [frames/s] f_large's throughput (the background worker of the async agents, inline in the
    # others), mean over routes reporting it
    large_fps: float | None = None
    # Ability -> % of its evaluated routes that succeeded, with no Traffic_Signs junction credit.
    ability_success: dict | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["missing_routes"] = list(self.missing_routes)
        return d


def _std(values: Sequence[float]) -> float:
    """Sample standard deviation (N - 1); 0 for a single value."""
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def suite_scores(records: Sequence[Mapping], n_routes: int, comfort_mode: str = "b2d",
                 route_ids: Sequence[str] | None = None,
                 comfort: Mapping[str, float | None] | None = None) -> SuiteScore:
    """Suite aggregates of one seed's records (at most one per route).

    `n_routes`: the suite's route count N; records missing from it count as DS 0 and a failure
    in DS, SR, RC and IP, and are left out of ability denominators. `route_ids`: the suite's
    route ids, to name the missing ones. `comfort`: route id -> comfort 0..1 overriding the
    records' (e.g. rescored from Bench2Drive's metric_info.json files).
    """
    if comfort_mode not in T.COMFORT_MODES:
        raise ValueError(f"comfort_mode must be one of {T.COMFORT_MODES}, not {comfort_mode!r}")
    routes = [record_route(r) for r in records]
    dupes = sorted(r for r, n in Counter(routes).items() if n > 1)
    if dupes:
        raise ValueError(f"more than one record for route(s) {dupes[:5]}: score one seed at a time")
    if n_routes < len(records) or n_routes <= 0:
        raise ValueError(f"{len(records)} records but the suite has {n_routes} routes")
    n_missing = n_routes - len(records)
    missing = tuple(sorted(set(route_ids) - set(routes))) if route_ids is not None else ()

    pad = [0.0] * n_missing  # a missing route scores 0
    ds = [float(r["scores"]["score_composed"]) for r in records] + pad
    rc = [float(r["scores"]["score_route"]) for r in records] + pad
    ip = [float(r["scores"]["score_penalty"]) for r in records] + pad
    success = [is_success(r) for r in records]

    km = sum(record_route_length(r) * float(r["scores"]["score_route"]) / 100.0 / 1000.0
             for r in records)
    km_div = max(km, 0.001)  # the leaderboard's floor, so an empty run does not divide by 0
    per_km = {k: sum(len(r.get("infractions", {}).get(k, [])) for r in records) / km_div
              for k in T.INFRACTION_KEYS if k != "outside_route_lanes"}

    effs = [e for e in (efficiency_value(record_checkpoints(r)) for r in records) if e is not None]

    comforts = []
    for route, r in zip(routes, records):
        if comfort is not None and route in comfort:
            c = comfort[route]
        else:
            c = record_comfort(r, comfort_mode)
        if c is not None and not math.isnan(c):
            comforts.append(c)

    counts = {a: [0, 0] for a in T.ABILITY_NAMES}
    for r, ok in zip(records, success):
        for a in T.abilities_of(record_scenario_type(r)):
            credited = ok or (a == "Traffic_Signs" and traffic_signs_credit(r))
            counts[a][0] += int(credited)
            counts[a][1] += 1
    abilities = {a: (100.0 * k / n if n else None) for a, (k, n) in counts.items()}
    pure = {a: [0, 0] for a in T.ABILITY_NAMES}
    for r, ok in zip(records, success):
        for a in T.abilities_of(record_scenario_type(r)):
            pure[a][0] += int(ok)
            pure[a][1] += 1
    ability_success = {a: (100.0 * k / n if n else None) for a, (k, n) in pure.items()}
    defined = [v for v in abilities.values() if v is not None]
    # Bench2Drive's mean is the plain average of the five; a suite that lacks an ability's
    # types (small dev suites) averages the ones it has.
    abilities["mean"] = sum(defined) / len(defined) if defined else None

    lat = [_latency(r) for r in records]
    ms = [m for m, _ in lat if m is not None]
    modes = {mode for _, mode in lat if mode is not None}
    fps = [f for f in (_large_fps(r) for r in records) if f is not None]

    return SuiteScore(
        n_routes=n_routes,
        n_evaluated=len(records),
        n_missing=n_missing,
        missing_routes=missing,
        driving_score=sum(ds) / n_routes,
        success_rate=100.0 * sum(success) / n_routes,
        route_completion=sum(rc) / n_routes,
        infraction_penalty=sum(ip) / n_routes,
        driving_score_std=_std(ds),
        route_completion_std=_std(rc),
        infraction_penalty_std=_std(ip),
        n_success=int(sum(success)),
        km_driven=km,
        infractions_per_km=per_km,
        outside_route_km=sum(record_outside_route_m(r) for r in records) / 1000.0,
        efficiency=sum(effs) / len(effs) if effs else None,
        n_efficiency=len(effs),
        comfort=100.0 * sum(comforts) / len(comforts) if comforts else None,
        comfort_mode=comfort_mode,
        n_comfort=len(comforts),
        abilities=abilities,
        ability_counts=counts,
        latency_ms=sum(ms) / len(ms) if ms else None,
        latency_mode=(modes.pop() if len(modes) == 1 else "mixed") if modes else None,
        large_fps=sum(fps) / len(fps) if fps else None,
        ability_success=ability_success,
    )


# --- several seeds --------------------------------------------------------------------------

SEED_FIELDS = ("driving_score", "success_rate", "route_completion", "infraction_penalty",
               "efficiency", "comfort", "latency_ms", "large_fps")


def mean_std(values: Sequence[float | None]) -> dict:
    """{"mean", "std", "n"} over the values that are not None; std is the sample std (n - 1)."""
    v = [float(x) for x in values if x is not None]
    return {"mean": sum(v) / len(v) if v else None, "std": _std(v) if v else None, "n": len(v)}


def aggregate_seeds(scores: Sequence[SuiteScore]) -> dict:
    """Mean +- std over seeds: field -> {"mean", "std", "n"}, abilities under "abilities"."""
    out = {f: mean_std([getattr(s, f) for s in scores]) for f in SEED_FIELDS}
    out["abilities"] = {a: mean_std([s.abilities[a] for s in scores])
                        for a in (*T.ABILITY_NAMES, "mean")}
    out["n_seeds"] = len(scores)
    out["n_missing"] = [s.n_missing for s in scores]
    return out
