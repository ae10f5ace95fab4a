"""The Gymnasium ids: one per scenario type and one over a suite, registered on `import eta_bench`.

Light on purpose: it names entry points as strings, so registering imports no simulator code.
"""
from __future__ import annotations

import gymnasium

from eta_bench.metrics.tables import ALL_SCENARIO_TYPES

ENV_PREFIX = "eta_bench/"
SUITE_ENV_ID = f"{ENV_PREFIX}Suite-v0"


def env_id(scenario_type: str) -> str:
    return f"{ENV_PREFIX}{scenario_type}-v0"


def register_all() -> list[str]:
    """Register `eta_bench/<Type>-v0` for every Bench2Drive type and `eta_bench/Suite-v0`.

    No `max_episode_steps`: an episode ends by itself, as its route does in the runner (the tick
    cap truncates it), so that a time limit never cuts it shorter than the benchmark scores it.
    Returns the ids of the types, then the suite id.
    """
    ids = []
    for name in ALL_SCENARIO_TYPES:
        eid = env_id(name)
        if eid not in gymnasium.registry:
            gymnasium.register(id=eid, entry_point="eta_bench.scenarios.gym:make_type_env",
                               kwargs={"scenario_type": name})
        ids.append(eid)
    if SUITE_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=SUITE_ENV_ID, entry_point="eta_bench.scenarios.gym:SuiteEnv",
                           kwargs={"suite": "train"})
    return ids + [SUITE_ENV_ID]
