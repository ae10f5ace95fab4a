"""A cruise-like policy on two eta-bench envs at once, through Gymnasium's AsyncVectorEnv.

Each env draws a route of the `train` suite per reset; the policy steers to the next target
point and holds 8 m/s, blind to everything else. With the default reward an episode's return
is the driving score the benchmark gives the route. Run: python examples/gym_vector.py
"""
import gymnasium as gym
import numpy as np

import eta_bench  # noqa: F401  (registers the eta_bench/ ids)

CONFIG = {"observation": {"type": "Dict", "keys": ["speed", "target_points"]}}


def policy(obs: dict) -> np.ndarray:
    """Shape: (N, 2) controls (acceleration, steering) in [-1, 1] for N envs."""
    x, y = obs["target_points"][:, 0, 0], obs["target_points"][:, 0, 1]  # ego frame [m]
    steer = np.clip(np.arctan2(y, x) / (np.pi / 4), -1, 1)
    acc = np.clip((8.0 - obs["speed"][:, 0]) / 5.0, -1, 1)
    return np.stack([acc, steer], axis=1)


def main(seed: int = 0, num_envs: int = 2, suite: str = "train") -> list[dict]:
    """One episode per env; returns each one's route, return and final DS."""
    envs = gym.vector.AsyncVectorEnv(
        [lambda: gym.make("eta_bench/Suite-v0", suite=suite, config=CONFIG)] * num_envs)
    obs, info = envs.reset(seed=seed)
    routes = list(info["route_id"])
    returns, done = np.zeros(num_envs), np.zeros(num_envs, dtype=bool)
    out: list[dict | None] = [None] * num_envs
    while not done.all():
        obs, reward, terminated, truncated, info = envs.step(policy(obs))
        returns += np.where(done, 0.0, reward)
        for i in np.flatnonzero((terminated | truncated) & ~done):
            out[i] = {"route_id": routes[i], "return": float(returns[i]),
                      "driving_score": float(info["driving_score"][i])}
            done[i] = True
    envs.close()
    return out


if __name__ == "__main__":
    for i, r in enumerate(main()):
        print(f"env {i}: route {r['route_id']}: return {r['return']:.2f}, DS {r['driving_score']:.2f}")
