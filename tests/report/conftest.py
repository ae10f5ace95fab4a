"""Small results folders cut from the committed world-1 runs, and a site built from them."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from eta_bench.results import refresh

ROOT = Path(__file__).resolve().parents[2]
WORLD_V1 = ROOT / "results" / "world_v1"
N = 12  # routes kept from each committed run


def cut(src: Path, dst: Path, n: int = N, world: int | None = None) -> Path:
    """The first n records of a committed results file as a results file of n routes."""
    data = json.loads(src.read_text(encoding="utf-8"))
    records = data["_checkpoint"]["records"][:n]
    if world is not None:
        records = [{**r, "eta_bench": {**r["eta_bench"], "world_version": world}} for r in records]
    data["_checkpoint"] = {**data["_checkpoint"], "records": records}
    data["eta_bench"] = {**data["eta_bench"], "n_routes": n}
    dst.mkdir(parents=True, exist_ok=True)
    (dst / "results.json").write_text(json.dumps(refresh(data)), encoding="utf-8")
    return dst


@pytest.fixture(scope="session")
def two_runs(tmp_path_factory) -> list[Path]:
    base = tmp_path_factory.mktemp("results")
    return [cut(WORLD_V1 / "cruise_bench2drive220" / "results.json", base / "cruise"),
            cut(WORLD_V1 / "expert_bench2drive220" / "results.json", base / "expert")]


@pytest.fixture(scope="session")
def site(two_runs, tmp_path_factory) -> Path:
    from eta_bench.report import build_site

    return build_site([str(p) for p in two_runs], tmp_path_factory.mktemp("site") / "site")


# A cruise run on the smoke suite in world 2 (`eta-bench run --agent cruise --suite smoke`),
# results only: two routes failed, three completed.
SMOKE = Path(__file__).parent / "data" / "cruise_smoke"


@pytest.fixture(scope="session")
def smoke_site(tmp_path_factory) -> Path:
    from eta_bench.report import build_site

    return build_site([str(SMOKE)], tmp_path_factory.mktemp("smoke_site") / "site")
