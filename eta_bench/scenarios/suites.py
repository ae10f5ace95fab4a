"""Route suites: TOML data files under scenarios/, loaded, validated and generated here."""
from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eta_bench.scenarios import registry
from eta_bench.scenarios.registry import ScenarioError
from eta_bench.sim import weather as wx
from eta_bench.sim.world import RouteSpec

ROOT = Path(os.environ.get("ETA_BENCH_ROOT", Path(__file__).resolve().parents[2]))
SUITE_DIR = ROOT / "scenarios"
N_WEATHERS = len(wx.PRESETS)  # a route's weather indexes sim.weather.PRESETS
ROUTE_KEYS = {"route_id", "type", "params", "seed", "town", "weather", "index"}


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    routes: tuple[RouteSpec, ...]
    path: str

    def __len__(self) -> int:
        return len(self.routes)

    def select(self, ids: list[str]) -> "Suite":
        known = {r.route_id: r for r in self.routes}
        missing = [i for i in ids if i not in known]
        if missing:
            raise ScenarioError(f"{self.path}: no route '{missing[0]}' in suite {self.name}")
        return Suite(self.name, self.description, tuple(known[i] for i in ids), self.path)


def suite_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    return SUITE_DIR / f"{name_or_path}.toml"


def load_suite(name_or_path: str) -> Suite:
    """Read and validate a suite; errors name the file, the route and the field."""
    path = suite_path(name_or_path)
    if not path.is_file():
        known = sorted(q.stem for q in SUITE_DIR.glob("*.toml")) if SUITE_DIR.is_dir() else []
        raise ScenarioError(f"suite not found: {name_or_path} (known suites: {', '.join(known)})")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not a valid TOML file: {exc}") from exc
    routes_raw = data.get("route")
    if not isinstance(routes_raw, list) or not routes_raw:
        raise ScenarioError(f"{path}: no [[route]] entries")
    routes, seen = [], set()
    for k, r in enumerate(routes_raw):
        rid = str(r.get("route_id", f"#{k + 1}"))
        where = f"{path}: route {rid}"
        unknown = sorted(set(r) - ROUTE_KEYS)
        if unknown:
            raise ScenarioError(f"{where}: unknown field '{unknown[0]}'")
        for field in ("route_id", "type"):
            if field not in r:
                raise ScenarioError(f"{where}: missing field '{field}'")
        if rid in seen:
            raise ScenarioError(f"{where}: duplicate route_id")
        seen.add(rid)
        st = registry.get(str(r["type"]), where)
        for field, typ in (("seed", int), ("index", int), ("town", str)):
            if field in r and not isinstance(r[field], typ):
                raise ScenarioError(f"{where}: field '{field}' must be {typ.__name__}, got {r[field]!r}")
        weather = r.get("weather", 0)
        if isinstance(weather, bool) or not isinstance(weather, (int, str)):
            raise ScenarioError(f"{where}: field 'weather' must be a preset index or name, got {weather!r}")
        try:
            weather = wx.index_of(weather)
        except ValueError as exc:
            raise ScenarioError(f"{where}: field 'weather': {exc}") from exc
        params = r.get("params", {})
        if not isinstance(params, dict):
            raise ScenarioError(f"{where}: field 'params' must be a table")
        st.resolve(params, where)  # raises on an unknown or out-of-range parameter
        routes.append(RouteSpec(route_id=rid, type=st.name, params=dict(params),
                                seed=int(r.get("seed", 0)), town=str(r.get("town", st.towns[0])),
                                weather=weather, index=int(r.get("index", 0))))
    return Suite(str(data.get("name", path.stem)), str(data.get("description", "")), tuple(routes),
                 str(path))


# --- writing -------------------------------------------------------------------------------------

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def dumps_suite(name: str, description: str, routes: list[RouteSpec]) -> str:
    lines = [f"# Route suite '{name}': one [[route]] per route; params are the scenario type's",
             "# builder parameters (see `eta-bench scenarios` for their ranges).",
             f"name = {_toml_value(name)}", f"description = {_toml_value(description)}", ""]
    for r in routes:
        lines += ["[[route]]", f"route_id = {_toml_value(r.route_id)}", f"type = {_toml_value(r.type)}",
                  f"index = {r.index}", f"seed = {r.seed}", f"town = {_toml_value(r.town)}",
                  f"weather = {r.weather}  # {wx.NAMES[r.weather]}"]
        if r.params:
            lines.append("params = { " + ", ".join(
                f"{k} = {_toml_value(v)}" for k, v in sorted(r.params.items())) + " }")
        lines.append("")
    return "\n".join(lines)


def write_suite(path: Path, name: str, description: str, routes: list[RouteSpec]) -> None:
    """Write atomically: a half-written suite never replaces a good one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text(dumps_suite(name, description, routes))
    os.replace(tmp, path)


def _routes(per_type: int, seed0: int, id_prefix: str, rng_seed: int) -> list[RouteSpec]:
    rng = np.random.default_rng(rng_seed)
    out = []
    types = registry.all_types()
    for t_i, (name, st) in enumerate(types.items()):
        for k in range(per_type):
            n = len(out) + 1
            out.append(RouteSpec(route_id=f"{id_prefix}{n:04d}", type=name,
                                 params=st.sample_params(rng), seed=seed0 + n,
                                 town=st.towns[k % len(st.towns)], weather=int(rng.integers(N_WEATHERS)),
                                 index=k))
    return out


def generate(out_dir: Path = SUITE_DIR) -> dict[str, int]:
    """(Re)generate the standard suites from the declared parameter ranges."""
    b2d = _routes(5, 1000, "", 220)
    mini = [r for r in b2d if r.index == 0]
    smoke_types = ("Accident", "HardBreakRoute", "VanillaSignalizedTurnEncounterRedLight",
                   "MergerIntoSlowTraffic", "PedestrianCrossing")
    smoke = [r for r in mini if r.type in smoke_types]
    train = _routes(25, 100000, "T", 1100)
    write_suite(out_dir / "bench2drive220.toml", "bench2drive220",
                "Bench2Drive's protocol: 44 scenario types x 5 routes, varied parameters, "
                "layouts, weathers and seeds", b2d)
    write_suite(out_dir / "mini.toml", "mini", "One route per type (the first of each type in "
                "bench2drive220)", mini)
    write_suite(out_dir / "smoke.toml", "smoke", "A handful of routes across road families, for tests",
                smoke)
    write_suite(out_dir / "train.toml", "train", "Training routes for demonstrations: 25 per type, "
                "seeds and parameters disjoint from the evaluation suites", train)
    return {"bench2drive220": len(b2d), "mini": len(mini), "smoke": len(smoke), "train": len(train)}


FRESH_SEED0 = 10_000_000  # route seeds of fresh suites start here: disjoint from the committed ones
FRESH_MAX_PER_TYPE = 20


def fresh_suite(per_type: int, seed: int) -> list[RouteSpec]:
    """A suite drawn anew from the declared parameter ranges: per_type routes of every type,
    parameters, towns and weathers from `seed`, route seeds disjoint from every committed suite
    (bench2drive220 from 1001, train from 100001) and from other fresh seeds. For a check that
    an agent is not tuned to the committed routes; not a baseline."""
    if not 1 <= per_type <= FRESH_MAX_PER_TYPE:
        raise ScenarioError(f"fresh suite: per_type must be 1..{FRESH_MAX_PER_TYPE}, "
                            f"got {per_type}")
    if seed < 0:
        raise ScenarioError(f"fresh suite: seed must be >= 0, got {seed}")
    return _routes(per_type, FRESH_SEED0 + 1000 * seed, "F", FRESH_SEED0 + seed)


if __name__ == "__main__":
    print(generate())
