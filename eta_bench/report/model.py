"""What the results site shows, computed from results files: runs, routes, DS lost, differences."""
from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from eta_bench.leaderboard import RunGroup, load_groups, load_rows
from eta_bench.metrics import tables as T
from eta_bench.metrics.route import is_success
from eta_bench.metrics.suite import record_route, record_scenario_type
from eta_bench.results import METRIC_INFO_NAME, SEED_PREFIX, ResultsError, record_world_version

_AT = re.compile(r"at \(x=(-?[\d.]+), y=(-?[\d.]+)")
_HIT = re.compile(r"type=(\S+) and id=(\S+)")
_PCT = re.compile(r"\((-?[\d.]+)% of the completed route\)")
_PENALTY_BY_KEY = {k.value: v for k, v in T.PENALTY.items() if v < 1.0}
INCOMPLETE = "route not completed"
COMPARE_DS = 10.0  # [DS points] two runs of a route differ by more than this, or in status


@dataclass
class Route:
    """One record of one run, with what its page needs."""

    run: int  # index of its run
    index: int  # position in the run's route list
    record: dict
    seed: str  # seed label (file#repK)
    seed_index: int  # the repetition within its results file (`--seeds`)
    seed_no: int  # the seed's position among its run's seeds (files and repetitions)
    results_dir: Path
    world_version: int | None

    @property
    def key(self) -> tuple[str, int]:
        return record_route(self.record), self.seed_no

    @property
    def route(self) -> str:
        return record_route(self.record)

    @property
    def type(self) -> str:
        return record_scenario_type(self.record)

    @property
    def abilities(self) -> tuple[str, ...]:
        return T.abilities_of(self.type)

    @property
    def status(self) -> str:
        return self.record["status"]

    @property
    def success(self) -> bool:
        return is_success(self.record)

    @property
    def ds(self) -> float:
        return float(self.record["scores"]["score_composed"])

    @property
    def rc(self) -> float:
        return float(self.record["scores"]["score_route"])

    @property
    def penalty(self) -> float:
        return float(self.record["scores"]["score_penalty"])

    @property
    def termination(self) -> str:
        return str((self.record.get("eta_bench") or {}).get("termination") or "-")

    @property
    def infractions(self) -> dict[str, list[str]]:
        return {k: v for k, v in self.record["infractions"].items() if v}

    @property
    def page(self) -> str:
        name = _safe(self.record.get("save_name") or self.record["route_id"])
        seed = f"_seed{self.seed_no}" if self.seed_no else ""
        return f"run{self.run}/route_{name}{seed}.html"

    def metric_info_path(self) -> Path:
        return self.results_dir / str(self.record.get("save_name")) / METRIC_INFO_NAME

    def video_path(self) -> Path:
        name = f"{self.route}_rep{self.seed_index}.mp4"
        if self.results_dir.name.startswith(SEED_PREFIX):  # a seed's folder: videos are the run's
            return self.results_dir.parent / "videos" / name
        return self.results_dir / "videos" / name

    def trajectory(self):
        """(x, y) arrays [m] from the route's metric_info.json, or None where none was written."""
        import numpy as np

        path = self.metric_info_path()
        if not path.is_file():
            return None
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise ResultsError(f"{path}: cannot read metric info ({e})") from None
        if not info:
            return None
        steps = sorted(info, key=int)
        xy = np.array([info[k]["location"][:2] for k in steps], float)
        return xy[:, 0], xy[:, 1]

    def marks(self) -> list[dict]:
        """Infractions with a place: kind, x, y, message, and the actor hit where there was one."""
        out = []
        for kind, msgs in self.infractions.items():
            for m in msgs:
                at = _AT.search(m)
                if not at:
                    continue
                hit = _HIT.search(m)
                out.append({"kind": kind, "x": float(at.group(1)), "y": float(at.group(2)),
                            "message": m, "actor": f"{hit.group(1)} {hit.group(2)}" if hit else None})
        return out

    def ds_lost(self) -> dict[str, float]:
        """100 - DS split into the incomplete route (100 - RC) and each infraction kind's share
        of RC x (1 - IP), shared by the logarithm of its penalty factors (IP is their product)."""
        lost = {}
        if self.rc < 100.0:
            lost[INCOMPLETE] = 100.0 - self.rc
        logs = {}
        for kind, msgs in self.infractions.items():
            if kind == "outside_route_lanes":
                pct = _PCT.search(msgs[0])
                f = 1.0 - float(pct.group(1)) / 100.0 if pct else 1.0
                logs[kind] = -math.log(max(f, 1e-9))
            elif kind in _PENALTY_BY_KEY:
                logs[kind] = -len(msgs) * math.log(_PENALTY_BY_KEY[kind])
        by_penalty = self.rc * (1.0 - self.penalty)
        total = sum(logs.values())
        if by_penalty > 0 and total > 0:
            for kind, v in logs.items():
                if v > 0:
                    lost[kind] = by_penalty * v / total
        return lost

    def rerun(self, config: Mapping | None, suite: str) -> str:
        cfg = dict(config or {})
        agent = cfg.get("agent") or (self.record.get("eta_bench") or {}).get("agent") or "AGENT"
        parts = ["eta-bench", "run", "--agent", str(agent), "--suite", str(cfg.get("suite") or suite),
                 "--routes", self.route]
        if self.seed_index:
            parts += ["--seeds", str(self.seed_index + 1)]
        lat = cfg.get("latency")
        if lat not in (None, "off"):
            parts += ["--latency", str(lat)]
        if cfg.get("comfort_mode") not in (None, "b2d"):
            parts += ["--comfort", str(cfg["comfort_mode"])]
        parts += ["--video", "--out", f"runs/rerun_{_safe(str(agent))}_{self.route}"]
        return " ".join(_quote(p) for p in parts)


@dataclass
class Run:
    """One leaderboard row: an agent on a suite in one world, all its seeds."""

    index: int
    row: dict
    group: RunGroup
    routes: list[Route] = field(default_factory=list)
    config: dict | None = None

    @property
    def name(self) -> str:
        return self.row["agent"]

    @property
    def page(self) -> str:
        return f"run{self.index}/index.html"

    def lost_by(self, what: str) -> dict[str, float]:
        """Suite-mean DS points lost, by infraction kind ("kind") or by scenario type ("type");
        absent routes count 0 DS as in the leaderboard, so they are lost whole."""
        n = max(self.group.n_routes * max(len(self.group.seeds), 1), 1)
        out: dict[str, float] = {}
        for r in self.routes:
            if what == "kind":
                for k, v in r.ds_lost().items():
                    out[k] = out.get(k, 0.0) + v / n
            else:
                out[r.type] = out.get(r.type, 0.0) + (100.0 - r.ds) / n
        missing = self.row.get("missing_records") or 0
        if missing:
            key = "missing records" if what == "kind" else "(missing records)"
            out[key] = out.get(key, 0.0) + 100.0 * missing / n
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in s)


def _quote(s: str) -> str:
    return s if re.fullmatch(r"[\w./:=,+-]+", s) else "'" + s.replace("'", "'\\''") + "'"


def load_runs(paths: Sequence[str], comfort_mode: str = "b2d", mixed_versions: bool = False,
              n_routes: int | None = None) -> list[Run]:
    """The leaderboard's rows (same grouping, same world-version rule) with their records."""
    rows = load_rows(paths, n_routes=n_routes, comfort_mode=comfort_mode,
                     mixed_versions=mixed_versions)
    groups = load_groups(paths, n_routes=n_routes)
    if len(rows) != len(groups):  # load_rows builds its rows from these groups, in this order
        raise RuntimeError("leaderboard rows and run groups disagree")
    runs = []
    for i, (row, g) in enumerate(zip(rows, groups)):
        run = Run(i, row, g)
        for seed_no, (seed, recs) in enumerate(g.seeds.items()):
            path = Path(seed.rsplit("#", 1)[0])
            for rec in recs.values():
                eta = rec.get("eta_bench") or {}
                k = int(eta.get("seed_index", _rep(rec["route_id"])))
                run.routes.append(Route(i, len(run.routes), rec, seed, k, seed_no, path.parent,
                                        record_world_version(rec)))
        for f in g.files:
            try:
                meta = json.loads(Path(f).read_text(encoding="utf-8")).get("eta_bench") or {}
            except (OSError, ValueError):
                meta = {}
            if isinstance(meta, Mapping) and meta.get("config"):
                run.config = dict(meta["config"])
                break
        runs.append(run)
    return runs


def _rep(route_id: str) -> int:
    m = re.search(r"_rep(\d+)$", route_id)
    return int(m.group(1)) if m else 0


def differences(a: Run, b: Run, ds: float = COMPARE_DS) -> list[tuple[Route, Route]]:
    """Routes both runs drove (same route, same seed: its position among the run's seeds) that
    differ in status or by more than `ds` DS points."""
    mine = {r.key: r for r in a.routes}
    out = []
    for r in b.routes:
        m = mine.get(r.key)
        if m is not None and (m.status != r.status or abs(m.ds - r.ds) > ds):
            out.append((m, r))
    return sorted(out, key=lambda p: p[0].key)
