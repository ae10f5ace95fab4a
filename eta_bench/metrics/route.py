"""Per-route Bench2Drive scores (RC, IP, DS, status, efficiency) as pure functions of a log."""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from eta_bench.metrics import tables as T
from eta_bench.metrics.comfort import comfort
from eta_bench.record import EpisodeLog, Event, EventKind, Termination

# Kinds whose infraction strings come from the trace or the termination, not from logged
# events, so that a sim that also emits them as events is not counted twice.
_TRACE_DERIVED = (EventKind.MIN_SPEED, EventKind.OUTSIDE_ROUTE_LANES, EventKind.ROUTE_TIMEOUT)


def _trace(log: EpisodeLog, name: str) -> np.ndarray:
    """One trace array as float64, empty when the run has no trace (e.g. agent set-up failed)."""
    if not log.trace or name not in log.trace:
        return np.zeros(0)
    return np.asarray(log.trace[name], dtype=np.float64)


# --- route completion ---------------------------------------------------------------------


def route_completion(log: EpisodeLog) -> float:
    """RC in 0..100: route arc length passed / route length, 100 once the route is reached.

    The sim stores `progress` [m] with the leaderboard's 1 m route-point rule; like the
    leaderboard's RouteCompletionTest the percentage is rounded to 2 decimals.
    """
    if log.termination == Termination.REACHED:
        return 100.0
    progress = _trace(log, "progress")
    if progress.size == 0 or log.route_length <= 0:
        return 0.0
    rc = 100.0 * float(progress[-1]) / float(log.route_length)
    return round(min(max(rc, 0.0), 100.0), T.RC_ROUND_DIGITS)


def _progress_increments(log: EpisodeLog) -> np.ndarray:
    """Route distance [m] passed at each tick; the first tick counts from the route start.

    Shape: (T,). The leaderboard adds a passed route segment at the tick its index advances.
    """
    progress = _trace(log, "progress")
    if progress.size == 0:
        return progress
    return np.clip(np.diff(progress, prepend=0.0), 0.0, None)


def _outside_route(log: EpisodeLog) -> tuple[float, float]:
    """(metres of route passed while outside the route lanes, that as % of the route passed).

    Port of the leaderboard's OutsideRouteLanesTest: it weighs each tick by the route distance
    passed at that tick (route-point increments), not by the ego's own x, y path, so the
    percentage is a share of the *completed route* and can never exceed 100.
    """
    inc = _progress_increments(log)
    off = _trace(log, "off_route")
    if inc.size == 0 or off.size != inc.size:
        return 0.0, 0.0
    total = float(inc.sum())
    if total <= 0.0:
        return 0.0, 0.0
    wrong = float(inc[off > 0.5].sum())
    return wrong, 100.0 * wrong / total


def outside_route_pct(log: EpisodeLog) -> float:
    """% of the completed route driven with `off_route` == 1 (0..100)."""
    return _outside_route(log)[1]


# --- efficiency ---------------------------------------------------------------------------


def efficiency_checkpoints(log: EpisodeLog) -> list[float]:
    """Bench2Drive's efficiency checkpoint values [%] (MinimumSpeedRouteTest, 20 checkpoints).

    Exact port of the leaderboard criterion, which is what "20 equal-distance checkpoints"
    means in practice:
    - the checkpoint distance is route_length / 20; at each tick, *before* that tick's speeds
      are accumulated, a checkpoint fires when progress - progress at the previous checkpoint
      is strictly greater than it, and the segment restarts at the current progress (not at a
      multiple of the checkpoint distance), so with 1 m route points segments are a little
      longer than L/20 and a route usually yields fewer than 20 regular checkpoints;
    - only ticks with background traffic (traffic_speed not NaN) are accumulated, both for the
      ego and for the traffic; p = 100 * mean(ego speed) / mean(traffic speed) over them,
      rounded to 2 decimals, and the integer 100 when there were none (or traffic stood still);
    - after the last tick a final checkpoint is added when progress / route_length > 0.95,
      from whatever was accumulated since the previous one.
    """
    progress = _trace(log, "progress")
    speed = _trace(log, "speed")
    traffic = _trace(log, "traffic_speed")
    if progress.size == 0 or log.route_length <= 0:
        return []
    checkpoint_dist = float(log.route_length) / T.EFFICIENCY_CHECKPOINTS

    values: list[float] = []
    ego_sum = traffic_sum = 0.0
    points = 0

    def checkpoint_value() -> float:
        if points > 0 and traffic_sum:
            return round((ego_sum / points) / (traffic_sum / points) * 100.0, 2)
        return 100  # the leaderboard's integer default, kept so the string matches exactly

    current = 0.0
    for t in range(progress.size):
        if progress[t] - current > checkpoint_dist:
            values.append(checkpoint_value())
            current = float(progress[t])
            ego_sum = traffic_sum = 0.0
            points = 0
        if t < traffic.size and not math.isnan(traffic[t]):
            traffic_sum += float(traffic[t])
            ego_sum += float(speed[t])
            points += 1
    if float(progress[-1]) / float(log.route_length) > T.EFFICIENCY_LAST_FRACTION:
        values.append(checkpoint_value())
    return values


def min_speed_strings(checkpoints: list[float]) -> list[str]:
    """Bench2Drive's `min_speed_infractions` strings, one per checkpoint value."""
    return [T.MIN_SPEED_MESSAGE.format(pct=v) for v in checkpoints]


def efficiency_value(checkpoints: list[float]) -> float | None:
    """Route efficiency [%]: mean of the checkpoint values <= 1000 %, None if there are none."""
    kept = [float(v) for v in checkpoints if float(v) <= T.EFFICIENCY_MAX]
    return sum(kept) / len(kept) if kept else None


# --- infractions, penalty, status ---------------------------------------------------------


def _carla_message(key: str, x: float, y: float, other: str | None = None,
                   other_id: int | None = None) -> str:
    return T.INFRACTION_MESSAGES[key].format(
        x=round(float(x), 3), y=round(float(y), 3), z=0.0,
        other=other or "unknown", id=other_id if other_id is not None else 0,
    )


def _event_message(e: Event) -> str:
    """The event's own text, else the leaderboard's message for its kind."""
    if e.detail:
        return e.detail
    return _carla_message(e.kind.value, e.x, e.y, e.other_kind, e.other_id)


def infractions(log: EpisodeLog) -> dict[str, list[str]]:
    """The record's `infractions`: every leaderboard key, each a list of strings.

    Logged events give one string each. Three keys come from the trace instead (any events of
    those kinds are ignored): `outside_route_lanes` (one string when any route distance was
    driven outside the lanes), `min_speed_infractions` (one string per efficiency checkpoint)
    and `route_timeout` (one 'Route timeout.' when the route timed out). A route that ended by
    deviation or blocking without the matching event gets one, at the last ego position.
    """
    out: dict[str, list[str]] = {k: [] for k in T.INFRACTION_KEYS}
    for e in log.events:
        if e.kind in _TRACE_DERIVED:
            continue
        out[e.kind.value].append(_event_message(e))

    meters, pct = _outside_route(log)
    if meters > 0.0:
        out["outside_route_lanes"].append(
            T.OUTSIDE_LANES_MESSAGE.format(meters=round(meters, 3), pct=round(pct, 2)))
    out["min_speed_infractions"] = min_speed_strings(efficiency_checkpoints(log))
    if log.termination == Termination.ROUTE_TIMEOUT or log.events_of(EventKind.ROUTE_TIMEOUT):
        out["route_timeout"] = [T.INFRACTION_MESSAGES["route_timeout"]]

    x, y = _trace(log, "x"), _trace(log, "y")
    last = (float(x[-1]), float(y[-1])) if x.size else (0.0, 0.0)
    if log.termination == Termination.ROUTE_DEVIATION and not out["route_dev"]:
        out["route_dev"].append(_carla_message("route_dev", *last))
    if log.termination == Termination.BLOCKED and not out["vehicle_blocked"]:
        out["vehicle_blocked"].append(_carla_message("vehicle_blocked", *last))
    return out


def num_infractions(infr: Mapping[str, list]) -> int:
    """The leaderboard's count: every string of every key, min-speed strings included."""
    return sum(len(v) for v in infr.values())


def infraction_penalty(log: EpisodeLog) -> float:
    """IP in 0..1: product of the per-event factors, times (1 - outside-lanes % / 100) once."""
    ip = 1.0
    for e in log.events:
        ip *= T.PENALTY.get(e.kind, 1.0)
    ip *= 1.0 - outside_route_pct(log) / 100.0
    return round(ip, T.ROUND_DIGITS_SCORE)


def driving_score(log: EpisodeLog) -> float:
    """DS = RC x IP, in 0..100."""
    return round(max(route_completion(log) * infraction_penalty(log), 0.0), T.ROUND_DIGITS_SCORE)


def status(log: EpisodeLog) -> str:
    """The record's status string.

    A reached route is `Completed` when any infraction string exists and `Perfect` otherwise.
    As in Bench2Drive the efficiency checkpoints are infraction strings too, so a reached route
    (progress > 95 %) is in practice always `Completed`.
    """
    return _status(log.termination, num_infractions(infractions(log)))


def _status(termination: Termination, n_infractions: int) -> str:
    if termination == Termination.REACHED:
        return T.STATUS_COMPLETED if n_infractions > 0 else T.STATUS_PERFECT
    return T.FAILURE_STATUS[termination]


def is_success(record) -> bool:
    """Bench2Drive success: status Completed or Perfect and no infraction but min speed.

    `record` is a result record (dict with `status` and `infractions`) or a RouteScore.
    """
    if isinstance(record, Mapping):
        st, infr = record["status"], record["infractions"]
    else:
        st, infr = record.status, record.infractions
    if st not in T.SUCCESS_STATUSES:
        return False
    return all(not v for k, v in infr.items() if k not in T.SUCCESS_IGNORED_KEYS)


# --- everything at once -------------------------------------------------------------------


@dataclass(frozen=True)
class RouteScore:
    """All per-route numbers of one run, as they go into the results file."""

    route_id: str
    scenario_type: str
    seed: int
    agent: str
    route_completion: float  # RC, 0..100
    infraction_penalty: float  # IP, 0..1
    driving_score: float  # DS, 0..100
    status: str
    success: bool
    infractions: dict  # key -> list[str], all leaderboard keys
    num_infractions: int
    outside_route_pct: float  # [%] of the completed route
    outside_route_m: float  # [m] of route passed outside the route lanes
    efficiency_checkpoints: tuple[float, ...]  # [%] per checkpoint
    efficiency: float | None  # [%] mean of checkpoints <= 1000 %, None without checkpoints
    comfort_b2d: float | None  # 0..1, Bench2Drive's script; None below 3 samples
    comfort_physical: float | None  # 0..1, correct units and derivatives
    comfort_mode: str  # which of the two `comfort` is
    comfort: float | None  # 0..1
    route_length: float  # [m]
    km_driven: float  # [km] route_length x RC / 100 / 1000
    junction_progress: float | None  # [m] first junction along the route, if any


def _finite_or_none(v: float) -> float | None:
    return None if v is None or math.isnan(v) else float(v)


def score_route(log: EpisodeLog, comfort_mode: str = "b2d") -> RouteScore:
    """Score one run; `comfort_mode` ("b2d" or "physical") picks the headline comfort."""
    if comfort_mode not in T.COMFORT_MODES:
        raise ValueError(f"comfort_mode must be one of {T.COMFORT_MODES}, not {comfort_mode!r}")
    rc = route_completion(log)
    ip = infraction_penalty(log)
    infr = infractions(log)
    n_infr = num_infractions(infr)
    st = _status(log.termination, n_infr)
    cps = efficiency_checkpoints(log)
    wrong_m, wrong_pct = _outside_route(log)
    c = {m: _finite_or_none(comfort(log, mode=m)) for m in T.COMFORT_MODES}
    return RouteScore(
        route_id=log.route_id,
        scenario_type=log.scenario_type,
        seed=log.seed,
        agent=log.agent,
        route_completion=rc,
        infraction_penalty=ip,
        driving_score=round(max(rc * ip, 0.0), T.ROUND_DIGITS_SCORE),
        status=st,
        success=is_success({"status": st, "infractions": infr}),
        infractions=infr,
        num_infractions=n_infr,
        outside_route_pct=wrong_pct,
        outside_route_m=wrong_m,
        efficiency_checkpoints=tuple(cps),
        efficiency=efficiency_value(cps),
        comfort_b2d=c["b2d"],
        comfort_physical=c["physical"],
        comfort_mode=comfort_mode,
        comfort=c[comfort_mode],
        route_length=float(log.route_length),
        km_driven=float(log.route_length) * rc / 100.0 / 1000.0,
        junction_progress=log.junction_progress,
    )
