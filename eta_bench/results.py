"""CARLA-leaderboard results files: records from EpisodeLogs, atomic writes, resume by key."""
from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

import eta_bench
from eta_bench.metrics import tables as T
from eta_bench.metrics.comfort import trace_to_metric_info
from eta_bench.metrics.route import score_route
from eta_bench.metrics.suite import parse_route_id, record_route
from eta_bench.record import DT, EpisodeLog

METRIC_INFO_NAME = "metric_info.json"


class ResultsError(Exception):
    """A results file that cannot be read or does not have the leaderboard's structure."""


# --- JSON helpers ---------------------------------------------------------------------------


def _jsonable(obj):
    """Plain-JSON copy: numpy scalars and arrays to Python, NaN and inf to None."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def atomic_write_json(path: str | os.PathLike, obj, indent: int | None = 2) -> Path:
    """Write JSON so that a reader sees the old file or the new one, never half of one.

    Temp file in the same folder (os.replace is atomic only within a file system), fsync of
    the file before the rename and of the folder after it, temp file removed on any error.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_jsonable(obj), indent=indent, allow_nan=False)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable; not possible on every platform
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return path
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
    return path


# --- one record -----------------------------------------------------------------------------


def _latency(extra: Mapping) -> dict:
    """The agent's latency figures from EpisodeLog.extra, normalised.

    Accepted: extra["latency"] = {"mean_ms": ..., "mode": ..., anything else}, or a number
    [ms], or the flat extra["latency_ms"] [ms] and extra["latency_mode"]. The result always
    has mean_ms and mode (None when unknown).
    """
    raw = extra.get("latency")
    lat = {"mean_ms": float(raw)} if isinstance(raw, (int, float)) else dict(raw or {})
    lat.setdefault("mean_ms", extra.get("latency_ms"))
    lat.setdefault("mode", extra.get("latency_mode"))
    return lat


def route_name(route_id: str, seed_index: int) -> str:
    """The leaderboard route id: RouteScenario_<id>_rep<k> (k = seed index)."""
    return f"RouteScenario_{route_id}_rep{seed_index}"


def save_name(log: EpisodeLog, seed_index: int) -> str:
    """Folder name of the route's per-tick files, as the leaderboard's minus its timestamp."""
    name = f"{route_name(log.route_id, seed_index)}_{log.town}_" \
           f"{log.scenario_type}_{log.scenario_index}_{log.weather}"
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def make_record(log: EpisodeLog, seed_index: int = 0, comfort_mode: str = "b2d", *,
                index: int = -1, version: str | None = None) -> dict:
    """A leaderboard route record for one run, with our numbers under record["eta_bench"].

    The CARLA fields come first, in the leaderboard's own order, so Bench2Drive's tools read
    the record unchanged; `index` is the record's position (the results file renumbers it).
    """
    s = score_route(log, comfort_mode=comfort_mode)
    return {
        "index": index,
        "route_id": route_name(log.route_id, seed_index),
        "scenario_name": f"{log.scenario_type}_{log.scenario_index}",
        "weather_id": log.weather,
        "save_name": save_name(log, seed_index),
        "status": s.status,
        "num_infractions": s.num_infractions,
        "infractions": {k: list(v) for k, v in s.infractions.items()},
        "scores": {
            "score_route": s.route_completion,
            "score_penalty": s.infraction_penalty,
            "score_composed": s.driving_score,
        },
        "meta": {
            "route_length": round(float(log.route_length), T.ROUND_DIGITS),
            "duration_game": round(log.duration_game, T.ROUND_DIGITS),
            "duration_system": round(float(log.duration_system), T.ROUND_DIGITS),
        },
        "town_name": log.town,
        "eta_bench": {
            "route": log.route_id,
            "scenario_type": log.scenario_type,
            "scenario_index": log.scenario_index,
            "seed": log.seed,
            "seed_index": seed_index,
            "agent": log.agent,
            "version": version or eta_bench.__version__,
            "world_version": log.world_version,
            "termination": log.termination.value,
            "success": s.success,
            "route_length": float(log.route_length),  # [m] unrounded
            "junction_progress": log.junction_progress,  # [m]
            "km_driven": s.km_driven,  # [km]
            "outside_route_pct": s.outside_route_pct,  # [%]
            "outside_route_m": s.outside_route_m,  # [m]
            "efficiency_checkpoints": list(s.efficiency_checkpoints),  # [%]
            "efficiency": s.efficiency,  # [%]
            "comfort_b2d": s.comfort_b2d,  # 0..1
            "comfort_physical": s.comfort_physical,  # 0..1
            "comfort_mode": comfort_mode,
            "comfort": s.comfort,  # 0..1, in comfort_mode
            "latency": _latency(log.extra),
            "ticks": log.ticks,
            "stood_at_end_s": stood_at_end(log),  # [s] the final stretch with the ego standing
            "detail": log.detail,
        },
    }


STAND_SPEED = 0.1  # [m/s] below it the ego stands (stood_at_end_s)


def stood_at_end(log: EpisodeLog) -> float:
    """[s] How long the ego had been standing (speed < STAND_SPEED) when the run ended: the
    length of the last unbroken run of such ticks. Tells an agent stopped for good at the tick
    cap (pinned against what it hit, or waiting forever) from one still on its way."""
    v = np.asarray((log.trace or {}).get("speed", ()), dtype=float)
    if not len(v):
        return 0.0
    moving = np.flatnonzero(v >= STAND_SPEED)
    n = len(v) if not len(moving) else len(v) - 1 - int(moving[-1])
    return round(n * DT, T.ROUND_DIGITS)


def record_world_version(record: Mapping) -> int | None:
    """The world version a record of ours was driven in (1 where it does not say: those
    predate the version); None for records of Bench2Drive's own files (CARLA)."""
    eta = record.get("eta_bench")
    if not isinstance(eta, Mapping):
        return None
    return int(eta.get("world_version", 1))


def record_key(record: Mapping) -> tuple[str, int]:
    """Resume key of a record: (our route id, seed); Bench2Drive records use the repetition."""
    eta = record.get("eta_bench") or {}
    if "seed" in eta:
        return record_route(record), int(eta["seed"])
    return parse_route_id(record["route_id"])


def driving_differences(a: Mapping, b: Mapping) -> tuple[int, list[str]]:
    """(routes both results hold, by record_key; save names of those among them that were driven
    differently). Driving is everything a record says but how long it took on this machine: the
    latency figures and the system time differ between any two runs of the same agent (the agent's
    name and the version are left out too, so that two agents can be compared). Of our own
    fields only those both records hold count, so that a field added later (stood_at_end_s)
    does not set apart the runs made before it."""
    def driving(record: Mapping, other: Mapping) -> dict:
        meta = {k: v for k, v in (record.get("meta") or {}).items() if k != "duration_system"}
        both = set(record.get("eta_bench") or {}) & set(other.get("eta_bench") or {})
        eta = {k: v for k, v in (record.get("eta_bench") or {}).items()
               if k in both and k not in ("latency", "agent", "version")}
        return {"status": record.get("status"), "scores": record.get("scores"),
                "infractions": record.get("infractions"), "meta": meta, "eta_bench": eta}

    mine = {record_key(r): r for r in a["_checkpoint"]["records"]}
    common = [(k, r) for k, r in ((record_key(r), r) for r in b["_checkpoint"]["records"]) if k in mine]
    return len(common), [r.get("save_name") or r["route_id"] for k, r in common
                         if driving(mine[k], r) != driving(r, mine[k])]


# --- the whole file -------------------------------------------------------------------------


def global_record(records: Sequence[Mapping], total_routes: int) -> dict:
    """The leaderboard's global record, as its compute_global_statistics computes it.

    Means are over `total_routes` (absent routes count 0), the std divides by total - 1 but
    sums only present records, infractions are per km driven except outside_route_lanes
    (km driven outside the lanes, parsed from the message as the leaderboard does).
    """
    total = max(int(total_routes), 1)
    score_keys = ("score_composed", "score_route", "score_penalty")
    gr = {
        "index": -1,
        "route_id": -1,
        "status": T.STATUS_PERFECT,
        "infractions": {k: 0 for k in T.INFRACTION_KEYS},
        "scores_mean": {k: 0.0 for k in score_keys},
        "scores_std_dev": {k: 0.0 for k in score_keys},
        "meta": {"total_length": 0.0, "duration_game": 0.0, "duration_system": 0.0,
                 "exceptions": []},
    }
    result = T.STATUS_PERFECT
    for r in records:
        for k in score_keys:
            gr["scores_mean"][k] += r["scores"][k] / total
        for k, src in (("total_length", "route_length"), ("duration_game", "duration_game"),
                       ("duration_system", "duration_system")):
            gr["meta"][k] += r.get("meta", {}).get(src, 0.0)
        route_result = "Failed" if "Failed" in r["status"] else r["status"]
        if route_result == "Failed":
            gr["meta"]["exceptions"].append([r["route_id"], r.get("index", -1), r["status"]])
            result = route_result
        elif result == T.STATUS_PERFECT and route_result != T.STATUS_PERFECT:
            result = route_result
    for k in score_keys:
        gr["scores_mean"][k] = round(gr["scores_mean"][k], T.ROUND_DIGITS_SCORE)
    gr["status"] = result
    if total > 1:
        for k in score_keys:
            ss = sum((r["scores"][k] - gr["scores_mean"][k]) ** 2 for r in records)
            gr["scores_std_dev"][k] = round(math.sqrt(ss / (total - 1)), T.ROUND_DIGITS)
    else:
        gr["scores_std_dev"] = {k: 0 for k in score_keys}

    km = 0.0
    for r in records:
        km += r.get("meta", {}).get("route_length", 0.0) / 1000 * r["scores"]["score_route"] / 100
        for k in T.INFRACTION_KEYS:
            msgs = r["infractions"].get(k, [])
            if k == "outside_route_lanes":
                gr["infractions"][k] += float(msgs[0].split(" ")[8]) / 1000 if msgs else 0.0
            else:
                gr["infractions"][k] += len(msgs)
    km = max(km, 0.001)
    for k in T.INFRACTION_KEYS:
        if k != "outside_route_lanes":
            gr["infractions"][k] /= km
        gr["infractions"][k] = round(gr["infractions"][k], T.ROUND_DIGITS)
    return gr


def new_results(*, suite: str | None = None, n_routes: int = 0, n_seeds: int = 1,
                agent: str | None = None, config: Mapping | None = None,
                sensors: Sequence[str] = (), comfort_mode: str = "b2d") -> dict:
    """An empty results document; our run description goes under the top-level "eta_bench"."""
    data = {
        "_checkpoint": {"global_record": {}, "progress": [0, n_routes * n_seeds], "records": []},
        "entry_status": "Started",
        "eligible": T.ELIGIBLE["Started"],
        "sensors": list(sensors),
        "values": [],
        "labels": [],
        "eta_bench": {
            "version": eta_bench.__version__,
            "world_version": eta_bench.world_version,
            "suite": suite,
            "n_routes": n_routes,
            "n_seeds": n_seeds,
            "agent": agent,
            "comfort_mode": comfort_mode,
            "config": dict(config) if config is not None else None,
        },
    }
    return refresh(data)


def refresh(data: Mapping) -> dict:
    """Recompute indices, progress, global record, values/labels and entry status."""
    data = dict(data)
    cp = dict(data["_checkpoint"])
    records = [dict(r, index=i) for i, r in enumerate(cp["records"])]
    meta = data.get("eta_bench") or {}
    planned = int(meta.get("n_routes") or 0) * int(meta.get("n_seeds") or 1)
    total = max(planned, len(records))
    cp["records"] = records
    cp["progress"] = [len(records), total]
    gr = global_record(records, total) if records else {}
    cp["global_record"] = gr
    data["_checkpoint"] = cp
    if gr:
        data["values"] = [str(gr["scores_mean"][key]) if key.startswith("score_")
                          else str(gr["infractions"][key]) for _, key in T.RESULT_LABELS]
        data["labels"] = [label for label, _ in T.RESULT_LABELS]
    if any(T.STATUS_SIMULATION_CRASHED in r["status"] for r in records):
        entry = "Crashed"
    elif records and len(records) >= total:
        entry = "Finished"
    else:
        entry = "Started"
    data["entry_status"] = entry
    data["eligible"] = T.ELIGIBLE[entry]
    return data


def add_record(data: Mapping, record: Mapping) -> dict:
    """New document with `record` added, replacing the record of the same (route, seed)."""
    key = record_key(record)
    records = list(data["_checkpoint"]["records"])
    for i, r in enumerate(records):
        if record_key(r) == key:
            records[i] = dict(record)
            break
    else:
        records.append(dict(record))
    return refresh({**data, "_checkpoint": {**data["_checkpoint"], "records": records}})


def done_keys(data: Mapping) -> set[tuple[str, int]]:
    """(route, seed) of every record present: what a resumed run can skip."""
    return {record_key(r) for r in data["_checkpoint"]["records"]}


def _fail(path, msg: str):
    raise ResultsError(f"{path}: {msg}")


def validate_results(data, path: str | os.PathLike = "<results>") -> dict:
    """Check the structure scoring relies on; ResultsError names the file and the problem.

    Accepts our files, the leaderboard's and Bench2Drive's merged.json (records only).
    """
    if not isinstance(data, dict):
        _fail(path, "not a results file: the top level is not a JSON object")
    cp = data.get("_checkpoint")
    if not isinstance(cp, dict):
        _fail(path, "not a results file: no '_checkpoint' object")
    records = cp.get("records")
    if not isinstance(records, list):
        _fail(path, "not a results file: '_checkpoint.records' is not a list")
    for i, r in enumerate(records):
        where = f"record {i}"
        if not isinstance(r, dict):
            _fail(path, f"{where} is not an object")
        if not isinstance(r.get("route_id"), str):
            _fail(path, f"{where} has no string 'route_id'")
        if not isinstance(r.get("status"), str):
            _fail(path, f"{where} ({r['route_id']}) has no string 'status'")
        scores = r.get("scores")
        if not isinstance(scores, dict) or not all(
                isinstance(scores.get(k), (int, float)) and not isinstance(scores.get(k), bool)
                for k in ("score_route", "score_penalty", "score_composed")):
            _fail(path, f"{where} ({r['route_id']}) lacks numeric scores "
                        "score_route/score_penalty/score_composed")
        infr = r.get("infractions")
        if not isinstance(infr, dict) or not all(isinstance(v, list) for v in infr.values()):
            _fail(path, f"{where} ({r['route_id']}) has no 'infractions' object of lists")
    return data


def load_results(path: str | os.PathLike) -> dict:
    """Read and validate a results file; ResultsError (one line, naming it) if it is not one.

    A run folder reads as one document: the records of all its seeds (load_run)."""
    if Path(path).is_dir():
        return load_run(path)
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except json.JSONDecodeError as e:
        _fail(path, f"not valid JSON ({e.msg} at line {e.lineno} column {e.colno})")
    except UnicodeDecodeError:
        _fail(path, "not valid JSON (not UTF-8 text)")
    except OSError as e:
        _fail(path, f"cannot be read ({e.strerror or e})")
    return validate_results(data, path)


def write_results(path: str | os.PathLike, data: Mapping) -> Path:
    """Atomically write a results document (after refreshing its derived fields)."""
    return atomic_write_json(path, refresh(data), indent=2)


def write_metric_info(log: EpisodeLog, out_dir: str | os.PathLike, name: str) -> Path:
    """Atomically write <out_dir>/<name>/metric_info.json: the per-tick comfort log."""
    return atomic_write_json(Path(out_dir) / name / METRIC_INFO_NAME,
                             trace_to_metric_info(log.trace) if log.ticks else {}, indent=None)


class ResultsFile:
    """One results file on disk, rewritten atomically after every route.

    metric_info.json files go to <results folder>/<save_name>/, where Bench2Drive's own tool
    looks for them when given that folder.
    """

    def __init__(self, path: str | os.PathLike, data: Mapping):
        self.path = Path(path)
        self.data = refresh(validate_results(dict(data), self.path))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ResultsFile":
        return cls(path, load_results(path))

    @classmethod
    def open(cls, path: str | os.PathLike, *, suite: str, n_routes: int, n_seeds: int = 1,
             agent: str | None = None, config: Mapping | None = None,
             sensors: Sequence[str] = (), comfort_mode: str = "b2d") -> "ResultsFile":
        """Resume the file if it exists (same suite, agent and config), else start one."""
        path = Path(path)
        if not path.exists():
            rf = cls(path, new_results(suite=suite, n_routes=n_routes, n_seeds=n_seeds,
                                       agent=agent, config=config, sensors=sensors,
                                       comfort_mode=comfort_mode))
            rf.write()
            return rf
        data = load_results(path)
        meta = dict(data.get("eta_bench") or {})
        for key, want in (("suite", suite), ("n_routes", n_routes), ("agent", agent),
                          ("config", None if config is None else _jsonable(config))):
            have = meta.get(key)
            if want is not None and have is not None and have != want:
                _fail(path, f"holds a run with another {key} ({have!r:.80} != {want!r:.80}); "
                            "use another output file to start a new run")
        have = int(meta.get("world_version", 1))
        if have != eta_bench.world_version:
            _fail(path, f"holds a run of world version {have}, this is world version "
                        f"{eta_bench.world_version}; use another output file to start a new run")
        meta.update(suite=suite, n_routes=n_routes, n_seeds=n_seeds,
                    comfort_mode=comfort_mode, version=eta_bench.__version__,
                    world_version=eta_bench.world_version)
        if agent is not None:
            meta["agent"] = agent
        if config is not None:
            meta["config"] = dict(config)
        data["eta_bench"] = meta
        if sensors:
            data["sensors"] = list(sensors)
        return cls(path, data)

    @property
    def records(self) -> list[dict]:
        return self.data["_checkpoint"]["records"]

    @property
    def comfort_mode(self) -> str:
        return (self.data.get("eta_bench") or {}).get("comfort_mode") or "b2d"

    def done_keys(self) -> set[tuple[str, int]]:
        return done_keys(self.data)

    def add(self, log: EpisodeLog, seed_index: int = 0) -> dict:
        """Score one run, write its metric_info.json, then the results file; returns the record."""
        record = make_record(log, seed_index, comfort_mode=self.comfort_mode)
        write_metric_info(log, self.path.parent, record["save_name"])
        self.add_record(record)
        return record

    def add_record(self, record: Mapping) -> None:
        self.data = add_record(self.data, record)
        self.write()

    def write(self) -> Path:
        return write_results(self.path, self.data)


# --- a run folder: one CARLA results file per seed, our summary beside them -----------------------
#
#   <out>/seed_<k>/results.json                   a whole Bench2Drive-style run of seed k
#   <out>/seed_<k>/<save_name>/metric_info.json   its per-tick comfort logs
#   <out>/summary.json                            the seeds together (our multi-seed summary)
#
# Bench2Drive's merge tool reads every *.json of the folder it is given as records of one run, one
# record per route; so each seed's folder holds that seed's file only. Runs written before this
# layout have one <out>/results.json holding every seed: they are still read (load_run, the
# leaderboard), not resumed.

SUMMARY_NAME = "summary.json"
SEED_PREFIX = "seed_"


def seed_dir(out: str | os.PathLike, seed_index: int) -> Path:
    return Path(out) / f"{SEED_PREFIX}{int(seed_index)}"


def seed_files(out: str | os.PathLike) -> list[Path]:
    """<out>/seed_<k>/results.json of a run folder, in seed order (k as a number)."""
    found = []
    for d in Path(out).glob(f"{SEED_PREFIX}*"):
        k = d.name[len(SEED_PREFIX):]
        if k.isdigit() and (d / "results.json").is_file():
            found.append((int(k), d / "results.json"))
    return [p for _, p in sorted(found)]


def load_run(out: str | os.PathLike) -> dict:
    """A run folder as one results document: the records of every seed file, in seed order, with
    the run's description (n_seeds: the seeds found). A folder of the one-file layout gives its
    results.json. ResultsError where the folder holds neither."""
    out = Path(out)
    files = seed_files(out)
    if not files:
        one = out / "results.json"
        if one.is_file():
            return load_results(one)
        _fail(out, "no results here (neither seed_<k>/results.json nor results.json)")
    docs = [load_results(f) for f in files]
    meta = dict(docs[0].get("eta_bench") or {})
    meta["n_seeds"] = len(docs)
    meta.pop("seed_index", None)
    records = [r for d in docs for r in d["_checkpoint"]["records"]]
    data = {**docs[0], "eta_bench": meta,
            "_checkpoint": {**docs[0]["_checkpoint"], "records": records}}
    return refresh(data)


def run_summary(files: Sequence["ResultsFile"], meta: Mapping) -> dict:
    """Our multi-seed summary of a run: per seed its file, progress, DS and SR as Bench2Drive's
    merge tool computes them from that file (sum / route count), and their mean and std."""
    from eta_bench.metrics.route import is_success

    n = int(meta.get("n_routes") or 0)
    seeds = []
    for rf in files:
        recs = rf.records
        k = int((rf.data.get("eta_bench") or {}).get("seed_index", len(seeds)))
        total = max(n, len(recs), 1)
        seeds.append({
            "seed_index": k,
            "results": f"{SEED_PREFIX}{k}/results.json",
            "progress": rf.data["_checkpoint"]["progress"],
            "entry_status": rf.data["entry_status"],
            "driving_score": sum(r["scores"]["score_composed"] for r in recs) / total,
            "success_rate": 100.0 * sum(bool(is_success(r)) for r in recs) / total,
        })

    def spread(key):
        v = np.array([s[key] for s in seeds], float)
        return {"mean": float(v.mean()) if v.size else None,
                "std": float(v.std(ddof=1)) if v.size > 1 else None}

    return {"eta_bench": {**dict(meta), "n_seeds": len(seeds), "layout": "seed folders",
                          "seeds": seeds, "driving_score": spread("driving_score"),
                          "success_rate": spread("success_rate")}}


class RunResults:
    """The results of a run folder: one ResultsFile per seed, and the summary, rewritten after
    every route (each file atomically)."""

    def __init__(self, out: str | os.PathLike, files: list[ResultsFile], meta: Mapping):
        self.out, self.files, self.meta = Path(out), files, dict(meta)

    @staticmethod
    def exists(out: str | os.PathLike) -> Path | None:
        """The file that says a run is in the folder (its summary, a seed's file, or a one-file
        run's results.json), or None."""
        out = Path(out)
        for p in (out / SUMMARY_NAME, *seed_files(out), out / "results.json"):
            if p.exists():
                return p
        return None

    @classmethod
    def open(cls, out: str | os.PathLike, *, suite: str, n_routes: int, n_seeds: int = 1,
             agent: str | None = None, config: Mapping | None = None,
             sensors: Sequence[str] = (), comfort_mode: str = "b2d",
             extra: Mapping | None = None) -> "RunResults":
        """Resume the run folder's seed files (same suite, agent and config), else start them;
        `extra` goes into every file's run description (e.g. latency_mode, batch)."""
        out = Path(out)
        one = out / "results.json"
        if one.exists() and not seed_files(out):
            load_results(one)  # a corrupt file is reported as such
            _fail(one, "is a run of the one-file layout (all seeds in one file), which is read "
                       "but not resumed; use another --out")
        files = []
        for k in range(n_seeds):
            rf = ResultsFile.open(seed_dir(out, k) / "results.json", suite=suite, n_routes=n_routes,
                                  n_seeds=1, agent=agent, config=config, sensors=sensors,
                                  comfort_mode=comfort_mode)
            rf.data["eta_bench"].update({"seed_index": k, **dict(extra or {})})
            rf.write()
            files.append(rf)
        meta = {k: v for k, v in files[0].data["eta_bench"].items() if k != "seed_index"}
        self = cls(out, files, meta)
        self.write_summary()
        return self

    @property
    def records(self) -> list[dict]:
        return [r for rf in self.files for r in rf.records]

    def done_keys(self) -> set[tuple[str, int]]:
        return set().union(*(rf.done_keys() for rf in self.files))

    def add(self, log: EpisodeLog, seed_index: int = 0) -> dict:
        """Score one run into its seed's file (and metric_info.json beside it), then the summary."""
        record = self.files[seed_index].add(log, seed_index=seed_index)
        self.write_summary()
        return record

    def write(self) -> None:
        for rf in self.files:
            rf.write()
        self.write_summary()

    def write_summary(self) -> Path:
        return atomic_write_json(self.out / SUMMARY_NAME, run_summary(self.files, self.meta))

    def as_document(self) -> dict:
        return load_run(self.out)
