"""`eta-bench failures`: each failed route gets one cause; the table adds up to the run."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from eta_bench.failures import cause, failure_counts, failure_table
from eta_bench.leaderboard import _records_of
from eta_bench.metrics.route import is_success

ROOT = Path(__file__).resolve().parents[1]
CRUISE = ROOT / "results" / "world_v2" / "cruise_bench2drive220"


def _rec(status="Completed", termination="reached", **inf):
    keys = ("collisions_layout", "collisions_pedestrian", "collisions_vehicle", "red_light",
            "stop_infraction", "outside_route_lanes", "min_speed_infractions",
            "yield_emergency_vehicle_infractions", "scenario_timeouts", "route_dev",
            "vehicle_blocked", "route_timeout")
    return {"status": status, "scenario_name": "Accident_0", "infractions": {k: inf.get(k, []) for k in keys},
            "eta_bench": {"termination": termination, "scenario_type": "Accident"}}


def test_one_cause_per_failed_route():
    assert cause(_rec()) is None
    assert cause(_rec(min_speed_infractions=["slow"])) is None  # not a failure in Bench2Drive
    blocked = "Failed - Agent got blocked"
    assert cause(_rec(blocked, "blocked", vehicle_blocked=["x"])) == "stopped"
    assert cause(_rec(blocked, "blocked", vehicle_blocked=["x"], collisions_layout=["c"])) == "stopped after contact"
    assert cause(_rec("Failed - Agent timed out", "route_timeout", route_timeout=["t"])) == "route timeout"
    assert cause(_rec("Failed - Agent deviated from the route", "route_deviation", route_dev=["d"])) == "left the route"
    cap = "Failed - TickRuntime"
    pinned = _rec(cap, "tick_runtime", collisions_vehicle=["v"])
    pinned["eta_bench"]["stood_at_end_s"] = 150.0
    assert cause(pinned) == "stood at tick cap after contact"
    pinned["eta_bench"]["stood_at_end_s"] = 2.0  # still on its way when the cap came
    assert cause(pinned) == "tick cap"
    waiting = _rec(cap, "tick_runtime")
    waiting["eta_bench"]["stood_at_end_s"] = 30.0
    assert cause(waiting) == "stood at tick cap"
    assert cause(_rec(cap, "tick_runtime")) == "tick cap"  # a record that does not say
    assert cause(_rec(collisions_vehicle=["v"], red_light=["r"])) == "collision"
    assert cause(_rec(red_light=["r"])) == "light or stop"
    assert cause(_rec(outside_route_lanes=["o"])) == "outside lanes"
    assert cause(_rec(yield_emergency_vehicle_infractions=["y"])) == "other infraction"


def test_the_table_adds_up_to_the_run():
    records = _records_of(CRUISE)
    counts = failure_counts(records)
    assert sum(c["routes"] for c in counts.values()) == len(records) == 220
    assert sum(c["successes"] for c in counts.values()) == sum(map(is_success, records))
    for c in counts.values():
        assert c["routes"] == sum(v for k, v in c.items() if k != "routes")
    table = failure_table(records)
    total = next(line for line in table.splitlines() if line.startswith("| **all**"))
    assert total.split(" | ")[1:3] == ["220", str(sum(map(is_success, records)))]
    res = subprocess.run([sys.executable, "-m", "eta_bench.cli", "failures", str(CRUISE)],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0 and res.stdout.strip() == table
    bad = subprocess.run([sys.executable, "-m", "eta_bench.cli", "failures", str(ROOT / "no_such_run")],
                         capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "no_such_run" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
