"""The README's camera pictures: one frame per weather preset on one route, and a day/night pair.

python -m eta_bench.sim.pictures --out docs/images
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from eta_bench.sim import weather as wx

SCALE = 2


def route_frame(scenario_type: str, seed: int, ticks: int, presets) -> list[np.ndarray]:
    """The camera frame after `ticks` ticks of gentle throttle on a type's default route, in each preset."""
    from eta_bench.scenarios.gym import make_type_env

    env = make_type_env(scenario_type, seed=seed)
    env.reset(seed=seed)
    for _ in range(ticks):
        env.tick([0.3, 0.0])
    scene = env.world.scene()
    e = env.world.ego
    return [env.camera.render(scene, float(e.position[0]), float(e.position[1]), float(e.heading),
                              ego_box_id=len(scene.boxes) - 1, weather=p) for p in presets]


def _label(img: np.ndarray, text: str) -> np.ndarray:
    big = cv2.resize(img, (img.shape[1] * SCALE, img.shape[0] * SCALE), interpolation=cv2.INTER_NEAREST)
    cv2.putText(big, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(big, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return big


def sheet(frames: list[np.ndarray], names: list[str], cols: int) -> np.ndarray:
    tiles = [_label(f, n) for f, n in zip(frames, names)]
    blank = np.zeros_like(tiles[0])
    while len(tiles) % cols:
        tiles.append(blank)
    return np.concatenate([np.concatenate(tiles[i:i + cols], axis=1) for i in range(0, len(tiles), cols)], axis=0)


def _write(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/images")
    args = ap.parse_args(argv)
    out = Path(args.out)
    frames = route_frame("SequentialLaneChange", 3, 40, wx.PRESETS)
    _write(out / "camera_presets.png", sheet(frames, list(wx.NAMES), 3))
    pair = route_frame("PedestrianCrossing", 5, 60, [wx.preset("ClearNoon"), wx.preset("ClearNight")])
    _write(out / "camera_day_night.png", sheet(pair, ["ClearNoon", "ClearNight"], 2))
    print(f"wrote {out / 'camera_presets.png'} and {out / 'camera_day_night.png'}")


if __name__ == "__main__":
    main()
