"""Renderable primitives of the world: what the camera and the bird's-eye sensor draw.

Frame: highway-env's, which is CARLA's: x forward/east, y to the right of x (south on a map
drawn with x to the right), z up; yaw measured from x towards y (clockwise seen from above).
Colours are RGB uint8 triples.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Layers of ground polygons, drawn in this order.
LAYER_SHOULDER = 0
LAYER_ROAD = 1
LAYER_MARKING = 2
LAYER_STOP_LINE = 3

COLOR_GRASS = (70, 110, 60)
COLOR_SHOULDER = (120, 115, 105)
COLOR_ROAD = (80, 80, 85)
COLOR_MARKING = (235, 235, 235)
COLOR_MARKING_YELLOW = (230, 200, 40)
COLOR_STOP_LINE = (250, 250, 250)
COLOR_SKY = (150, 185, 225)

LIGHT_RGB = {"red": (255, 30, 30), "yellow": (255, 200, 0), "green": (30, 230, 60)}


@dataclass(frozen=True)
class GroundPolygon:
    """A flat polygon on the ground (z = 0)."""

    points: np.ndarray  # Shape: (N, 2) world x, y [m], simple polygon, any winding
    color: tuple[int, int, int]
    layer: int = LAYER_ROAD
    when: str = ""  # "" always; "wet": only on a wet road; "night": only at night


@dataclass(frozen=True)
class Box:
    """An upright oriented box: vehicles, parked cars, cones, pedestrians, bicycles, doors."""

    x: float  # [m] centre
    y: float  # [m]
    yaw: float  # [rad]
    length: float  # [m] along yaw
    width: float  # [m]
    height: float  # [m]
    color: tuple[int, int, int]
    kind: str = "vehicle"  # vehicle | emergency | pedestrian | bicycle | cone | parked | door | debris
    z0: float = 0.0  # [m] bottom
    actor_id: int = -1  # with the scene's seed, picks the actor's look (camera.appearance)
    brake: bool = False  # decelerating (or held standing): brake lights lit
    indicator: int = 0  # -1 left, +1 right: changing lane or turning that way


@dataclass(frozen=True)
class LightHead:
    """A traffic-light head: a dark housing with one lit lamp of the current state."""

    x: float  # [m] pole position (beside or above the controlled lane, past the stop line)
    y: float
    z: float  # [m] height of the lamp centre
    yaw: float  # [rad] direction the lamp faces (towards approaching traffic)
    state: str  # "red" | "yellow" | "green"


@dataclass(frozen=True)
class Sign:
    """A stop sign on a post."""

    x: float
    y: float
    yaw: float  # [rad] direction the face looks at
    z: float = 2.0  # [m] centre of the plate
    kind: str = "stop"


@dataclass
class Scene:
    """Static ground (built once per route) and dynamic objects (rebuilt each tick)."""

    ground: list[GroundPolygon] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)
    lights: list[LightHead] = field(default_factory=list)
    signs: list[Sign] = field(default_factory=list)
    seed: int = 0  # route seed: actors' looks, the scenery, sensor noise
    time: float = 0.0  # [s] world time (blinking lamps)
    tick: int = 0  # frame index (sensor noise and exposure per frame)
    scenery: object | None = None  # a sim.scenery.Scenery: static solids beside the road
    ego_speed: float = 0.0  # [m/s] (motion blur)
