"""Where an agent fails: the routes of a run that are not Bench2Drive successes, by scenario type
and cause (`eta-bench failures RESULTS`).

Each failed route gets one cause, the first that applies:
- "stopped": the run ended blocked (the ego stood still for the blocked window) with no contact
  before; "stopped after contact": blocked after a collision of any kind;
- "stood at tick cap" / "stood at tick cap after contact": the tick cap (Failed - TickRuntime)
  ended it with the ego standing for its last STOOD_S or more (record field stood_at_end_s),
  "tick cap" otherwise (or where a record does not say);
- "route timeout", "left the route" (route deviation), "other end" (agent or simulation crash,
  setup failure);
- completed routes with an infraction: "collision" (vehicle, pedestrian or layout), "light or
  stop", "outside lanes", "other infraction" (yield to an emergency vehicle, scenario timeout).
"Stopped for good" in the summary counts the four stopped and stood causes.
"""
from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping

from eta_bench.metrics import tables as T
from eta_bench.metrics.route import is_success
from eta_bench.metrics.suite import record_scenario_type

CAUSES = ("stopped", "stopped after contact", "stood at tick cap", "stood at tick cap after contact",
          "tick cap", "route timeout", "left the route", "other end",
          "collision", "light or stop", "outside lanes", "other infraction")
STOPPED = CAUSES[:4]
STOOD_S = 10.0  # [s]
_COLLISIONS = ("collisions_vehicle", "collisions_pedestrian", "collisions_layout")


def cause(record: Mapping) -> str | None:
    """The cause of a failed route (None for a success)."""
    if is_success(record):
        return None
    inf = record["infractions"]
    hit = any(inf.get(k) for k in _COLLISIONS)
    end = record.get("eta_bench", {}).get("termination")
    if end == "blocked":
        return "stopped after contact" if hit else "stopped"
    if end == "tick_runtime":
        stood = record.get("eta_bench", {}).get("stood_at_end_s")
        if stood is None or stood < STOOD_S:
            return "tick cap"
        return "stood at tick cap after contact" if hit else "stood at tick cap"
    if end == "route_timeout":
        return "route timeout"
    if end == "route_deviation":
        return "left the route"
    if end not in (None, "reached"):
        return "other end"
    if hit:
        return "collision"
    if inf.get("red_light") or inf.get("stop_infraction"):
        return "light or stop"
    if inf.get("outside_route_lanes"):
        return "outside lanes"
    return "other infraction"


def failure_counts(records: Iterable[Mapping]) -> dict[str, Counter]:
    """scenario type -> Counter of causes, plus "routes" and "successes"."""
    out: dict[str, Counter] = defaultdict(Counter)
    for r in records:
        c = out[record_scenario_type(r)]
        c["routes"] += 1
        why = cause(r)
        c["successes" if why is None else why] += 1
    return dict(out)


def failure_table(records: Iterable[Mapping]) -> str:
    """A markdown table: one row per scenario type with a failure (ordered by ability, then
    type), the causes that occur as columns, a total row and the stopped-for-good share."""
    counts = failure_counts(records)
    total = sum(counts.values(), Counter())
    cols = [c for c in CAUSES if total[c]]
    order = {t: (min((i for i, a in enumerate(T.ABILITY_NAMES) if t in T.ABILITIES[a]), default=99), t)
             for t in counts}
    rows = [t for t in sorted(counts, key=order.get) if counts[t]["routes"] > counts[t]["successes"]]
    head = ["scenario type", "routes", "successes", *cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for t in rows + ["all"]:
        c = total if t == "all" else counts[t]
        cells = [f"**{t}**" if t == "all" else t, c["routes"], c["successes"], *(c[k] or "" for k in cols)]
        lines.append("| " + " | ".join(str(x) for x in cells) + " |")
    stopped = sum(total[c] for c in STOPPED)
    n = max(total["routes"], 1)
    lines.append("")
    lines.append(f"Stopped for good: {stopped} of {total['routes']} routes ({100.0 * stopped / n:.1f} %); "
                 f"route timeouts {total['route timeout']}; successes {total['successes']} "
                 f"({100.0 * total['successes'] / n:.1f} %).")
    return "\n".join(lines)
