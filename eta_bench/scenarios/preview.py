"""A picture of a scenario: front camera and bird's-eye view of a route's first frames."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def preview(scenario_type: str, out: str, seconds: float = 3.0, frames: int = 3,
            agent: str = "cruise") -> Path:
    """Rows at t = 0 .. seconds: camera (x2) beside the bird's-eye view, driven by `agent`."""
    import cv2

    from eta_bench.agents.base import load_agent
    from eta_bench.record import TICK_HZ
    from eta_bench.scenarios import registry
    from eta_bench.scenarios.gym import make_env
    from eta_bench.scenarios.suites import load_suite

    st = registry.get(scenario_type)
    try:
        route = next(r for r in load_suite("bench2drive220").routes if r.type == st.name)
    except Exception:
        from eta_bench.sim.world import RouteSpec

        route = RouteSpec(f"{st.name}_preview", st.name, {}, seed=0, town=st.towns[0])
    env = make_env(route)
    env.reset(seed=route.seed)
    drv = load_agent(agent)
    drv.reset(route)
    at = {int(round(k * seconds * TICK_HZ / max(frames - 1, 1))) for k in range(frames)}
    rows = []
    for tick in range(max(at) + 1):
        if tick in at:
            cam = env.render_camera()
            cam = cv2.resize(cam, (cam.shape[1] * 2, cam.shape[0] * 2), interpolation=cv2.INTER_NEAREST)
            bev = env.render_bev()
            h = max(cam.shape[0], bev.shape[0])
            row = np.zeros((h, cam.shape[1] + bev.shape[1], 3), np.uint8)
            row[:cam.shape[0], :cam.shape[1]] = cam
            row[:bev.shape[0], cam.shape[1]:] = bev
            cv2.putText(row, f"{st.name}  route {route.route_id}  t={tick / TICK_HZ:.1f}s", (6, h - 8),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
            rows.append(row)
        if env.termination is None:
            obs = env.observation(tuple(getattr(drv, "sensors", ())), bool(getattr(drv, "privileged", False)))
            env.tick(drv.act(obs))
    img = np.vstack(rows)
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    tmp.replace(path)
    return path
