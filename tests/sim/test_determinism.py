"""The same route, seed and controls give an identical EpisodeLog, in two processes."""
from __future__ import annotations

import subprocess
import sys

SCRIPT = """
import numpy as np
from eta_bench.scenarios import registry
from eta_bench.scenarios.gym import make_env
from eta_bench.sim.world import RouteSpec
route = RouteSpec("d", "{t}", {{}}, seed=11, town=registry.get("{t}").towns[0])
env = make_env(route)
env.reset(seed=route.seed)
rng = np.random.default_rng(7)
for _ in range(300):
    env.tick(rng.uniform(-0.3, 0.6, size=2) * [1.0, 0.1])
    img = env.render_camera()
log = env.episode_log("scripted")
import hashlib
print(log.fingerprint(), hashlib.sha256(img.tobytes()).hexdigest())
"""


def _run(t: str) -> str:
    out = subprocess.run([sys.executable, "-c", SCRIPT.format(t=t)], capture_output=True, text=True,
                         check=True)
    return out.stdout.strip()


def test_identical_episode_logs_across_processes():
    # ControlLoss: its control noise comes from the world's seeded generator.
    for t in ("SignalizedJunctionLeftTurn", "MergerIntoSlowTraffic", "ControlLoss"):
        a, b = _run(t), _run(t)
        assert a == b and len(a) == 129


def test_another_seed_gives_another_log():
    from eta_bench.scenarios import registry
    from eta_bench.scenarios.gym import make_env
    from eta_bench.sim.world import RouteSpec

    t = "SignalizedJunctionLeftTurn"
    route = RouteSpec("d", t, {}, seed=11, town=registry.get(t).towns[0])
    prints = []
    for seed in (route.seed, route.seed + 1):
        env = make_env(route)
        env.reset(seed=seed)
        for _ in range(200):
            env.tick([0.2, 0.0])
        prints.append(env.episode_log("x").fingerprint())
    assert prints[0] != prints[1]
