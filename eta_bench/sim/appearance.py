"""How each actor looks to the camera: parts, paint and lamps, drawn from realistic palettes.

An actor's look is a `Look`: upright boxes ("parts") in the actor's own frame with an albedo per
face, and "decals" (windows, wheels, lamps, stripes) that are quads on a part's face. The look is
chosen by a generator seeded with the route seed and the actor id only, never its kind: the kind
decides the shape (a car, a person, a cone) but the paint and clothing come from palettes that
moving cars, parked cars and people share where real ones do (a grey car, a grey coat).

Face indices: 0 front, 1 rear, 2 right, 3 left, 4 top, 5 bottom. A decal's (u, v) are the face's
own coordinates: u across it (0..1, between its two bottom corners in the camera's corner order),
v up it (0 at the part's bottom, 1 at its top; v < 0 reaches below the part, as wheels do).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# Decal roles: how a decal's colour depends on the frame (see camera.Camera._decal_colours).
PLAIN, TAIL, HEAD, IND_LEFT, IND_RIGHT, BAR_A, BAR_B, WINDOW_LIT, LAMP = range(9)
EMISSIVE_RGB = {
    "brake": (255, 36, 28), "tail": (190, 24, 22), "head": (255, 250, 228), "indicator": (255, 168, 0),
    "bar_a": (255, 30, 40), "bar_b": (40, 90, 255), "window": (120, 100, 66), "lamp": (255, 236, 190),
}

# Car paint: (RGB, share) after the world's fleet (white, black, grey and silver dominate).
PAINT = (
    ((226, 226, 222), 0.24), ((26, 27, 30), 0.19), ((108, 110, 114), 0.16), ((172, 174, 178), 0.12),
    ((38, 62, 122), 0.08), ((150, 24, 26), 0.08), ((170, 150, 118), 0.03), ((44, 80, 52), 0.03),
    ((24, 34, 66), 0.03), ((206, 172, 40), 0.01), ((204, 96, 30), 0.01), ((96, 26, 40), 0.02),
)
# Clothing shares the paint colours and adds the usual fabrics.
CLOTHES = tuple(c for c, _ in PAINT) + (
    (52, 70, 110), (40, 44, 60), (120, 96, 70), (180, 60, 60), (200, 200, 120), (70, 120, 80),
    (210, 140, 150), (150, 150, 160), (90, 60, 50), (230, 230, 230),
)
SKIN = ((236, 196, 170), (206, 160, 124), (160, 112, 80), (110, 72, 50), (74, 50, 38))
HAIR = ((30, 24, 20), (70, 46, 30), (140, 110, 70), (200, 180, 130), (120, 120, 120))
GLASS = (52, 62, 74)
TYRE = (22, 22, 24)
CONE = (236, 104, 22)
BAND = (238, 238, 238)


@dataclass(frozen=True)
class Look:
    """Parts and decals of one actor, in its frame (x along its heading, y to its right)."""

    parts: np.ndarray  # Shape: (P, 6) dx, dy, z0, length, width, height [m]
    albedo: np.ndarray  # Shape: (P, 6, 3) per-face colour, 0..255
    decal_part: np.ndarray  # Shape: (D,) part index
    decal_face: np.ndarray  # Shape: (D,)
    decal_uv: np.ndarray  # Shape: (D, 4) u0, u1, v0, v1
    decal_albedo: np.ndarray  # Shape: (D, 3)
    decal_role: np.ndarray  # Shape: (D,)
    radius: float  # [m] of a circle around the actor's centre holding every part


class _Builder:
    def __init__(self):
        self.parts, self.alb, self.decals = [], [], []

    def part(self, dx, dy, z0, l, w, h, color, top=None, sides=None, front=None, rear=None) -> int:
        c = np.array(color, float)
        faces = np.repeat(c[None], 6, axis=0)
        if sides is not None:
            faces[2] = faces[3] = sides
        if front is not None:
            faces[0] = front
        if rear is not None:
            faces[1] = rear
        if top is not None:
            faces[4] = top
        faces[5] = c * 0.5
        self.parts.append((dx, dy, z0, l, w, h))
        self.alb.append(faces)
        return len(self.parts) - 1

    def decal(self, part, face, u0, u1, v0, v1, color, role=PLAIN) -> None:
        self.decals.append((part, face, (u0, u1, v0, v1), color, role))

    def look(self) -> Look:
        p = np.array(self.parts, float).reshape(-1, 6)
        d = self.decals
        reach = np.hypot(np.abs(p[:, 0]) + p[:, 3] / 2, np.abs(p[:, 1]) + p[:, 4] / 2)
        return Look(p, np.array(self.alb, float).reshape(-1, 6, 3),
                    np.array([x[0] for x in d], np.intp), np.array([x[1] for x in d], np.intp),
                    np.array([x[2] for x in d], float).reshape(-1, 4),
                    np.array([x[3] for x in d], float).reshape(-1, 3),
                    np.array([x[4] for x in d], np.intp), float(reach.max(initial=0.5)))


def _pick(rng: np.random.Generator, table) -> tuple:
    cols = [c for c, _ in table]
    p = np.array([s for _, s in table], float)
    return cols[int(rng.choice(len(cols), p=p / p.sum()))]


def _jitter(rng: np.random.Generator, c, amount: float = 10.0) -> tuple:
    return tuple(float(np.clip(v + rng.uniform(-amount, amount), 0, 255)) for v in c)


def _car(b: _Builder, rng, length, width, height, paint, emergency=False) -> None:
    """A car: lower body on its wheels, a glass cabin with a painted roof, lamps and wheels."""
    model = int(rng.integers(4))  # sedan, hatchback, SUV, van-like: proportions only
    cabin_frac = (0.48, 0.56, 0.62, 0.78)[model]
    cabin_back = (0.10, 0.16, 0.10, 0.03)[model]
    body_frac = (0.5, 0.5, 0.56, 0.58)[model] if not emergency else 0.55
    ground = 0.28 if model < 2 else 0.34
    h_body = max(height * body_frac, 0.45)
    body_top = ground + h_body - 0.02
    h_cab = max(height - body_top, 0.3)
    body = b.part(0.0, 0.0, ground, length, width, h_body, paint)
    cab_l = length * cabin_frac
    cab = b.part(-length * cabin_back, 0.0, body_top, cab_l, width * 0.88, h_cab, GLASS, top=paint)
    for f in (2, 3):  # the B pillar between the side windows
        b.decal(cab, f, 0.46, 0.54, 0.0, 1.0, paint)
    # Wheels under the body, seen from the side and from behind or ahead.
    reach = -ground / h_body
    wheel_top = 0.55 * 0.6 / h_body - ground / h_body
    for f in (2, 3):
        for u0 in (0.12, 0.70):
            b.decal(body, f, u0, u0 + 0.18, reach, wheel_top, TYRE)
    for f in (0, 1):  # the wheels and the shade between them, seen from ahead or behind
        b.decal(body, f, 0.04, 0.96, reach, 0.04, TYRE)
    # Lamps: the rear ones light on braking (and at night); headlights at night; indicators.
    b.decal(body, 1, 0.05, 0.22, 0.6, 0.88, (112, 20, 22), TAIL)
    b.decal(body, 1, 0.78, 0.95, 0.6, 0.88, (112, 20, 22), TAIL)
    b.decal(body, 0, 0.06, 0.24, 0.6, 0.85, (196, 196, 188), HEAD)
    b.decal(body, 0, 0.76, 0.94, 0.6, 0.85, (196, 196, 188), HEAD)
    # Corner indicators: on the rear face u runs from its left corner to its right one, on the
    # front face from the right corner to the left one.
    b.decal(body, 1, 0.0, 0.05, 0.6, 0.88, (150, 92, 24), IND_LEFT)
    b.decal(body, 1, 0.95, 1.0, 0.6, 0.88, (150, 92, 24), IND_RIGHT)
    b.decal(body, 0, 0.0, 0.06, 0.6, 0.85, (150, 92, 24), IND_RIGHT)
    b.decal(body, 0, 0.94, 1.0, 0.6, 0.85, (150, 92, 24), IND_LEFT)
    b.decal(body, 1, 0.38, 0.62, 0.25, 0.5, (214, 212, 196))  # licence plate
    if emergency:
        bar = b.part(-length * cabin_back, 0.0, body_top + h_cab, 0.35, width * 0.7, 0.16, (60, 60, 66))
        for f in (0, 1, 2, 3):
            b.decal(bar, f, 0.0, 0.5, 0.0, 1.0, (120, 30, 30), BAR_A)
            b.decal(bar, f, 0.5, 1.0, 0.0, 1.0, (30, 40, 120), BAR_B)


def _person(b: _Builder, rng, dx: float, z0: float, scale: float, seated: bool = False) -> None:
    legs, shirt = CLOTHES[int(rng.integers(len(CLOTHES)))], CLOTHES[int(rng.integers(len(CLOTHES)))]
    skin, hair = SKIN[int(rng.integers(len(SKIN)))], HAIR[int(rng.integers(len(HAIR)))]
    h_leg = (0.45 if seated else 0.84) * scale
    b.part(dx, 0.0, z0, 0.24 * scale, 0.34 * scale, h_leg, legs)
    t0 = z0 + h_leg
    h_torso = 0.6 * scale
    torso = b.part(dx, 0.0, t0, 0.27 * scale, 0.46 * scale, h_torso, shirt)
    for f in (0, 1):  # arms, in the shirt's colour but darker at the hands
        b.decal(torso, f, 0.0, 0.12, 0.05, 1.0, _jitter(rng, shirt, 6))
        b.decal(torso, f, 0.88, 1.0, 0.05, 1.0, _jitter(rng, shirt, 6))
    b.part(dx, 0.0, t0 + h_torso, 0.22 * scale, 0.2 * scale, 0.26 * scale, skin, top=hair, rear=hair)


def look_for(seed: int, actor_id: int, kind: str, length: float, width: float, height: float) -> Look:
    """The look of an actor, the same for the same route seed and actor id."""
    return _look(int(seed), int(actor_id), kind, round(float(length), 3), round(float(width), 3),
                 round(float(height), 3))


@lru_cache(maxsize=4096)
def _look(seed: int, actor_id: int, kind: str, length: float, width: float, height: float) -> Look:
    rng = np.random.default_rng([seed & 0xFFFFFFFF, actor_id & 0xFFFFFFFF, 16])
    b = _Builder()
    if kind in ("vehicle", "parked", "accident", "ego"):
        paint = _jitter(rng, _pick(rng, PAINT), 8)
        if kind == "accident":
            paint = tuple(v * 0.8 for v in paint)
        _car(b, rng, length, width, height + rng.uniform(-0.08, 0.08), paint)
    elif kind == "emergency":
        scheme = int(rng.integers(3))  # ambulance, police, fire
        paint = ((232, 232, 228), (30, 32, 40), (176, 20, 22))[scheme]
        _car(b, rng, length, width, height, paint, emergency=True)
        stripe = ((190, 30, 30), (232, 232, 228), (230, 230, 230))[scheme]
        for f in (2, 3):
            b.decal(0, f, 0.0, 1.0, 0.35, 0.55, stripe)
    elif kind == "pedestrian":
        scale = float(rng.uniform(0.78, 1.08)) * height / 1.8
        _person(b, rng, 0.0, 0.0, scale)
    elif kind == "bicycle":
        frame = _jitter(rng, CLOTHES[int(rng.integers(len(CLOTHES)))], 10)
        bike = b.part(0.0, 0.0, 0.32, length * 0.85, 0.08, 0.42, frame)
        for f in (2, 3):
            for u0 in (0.0, 0.62):
                b.decal(bike, f, u0, u0 + 0.38, -0.76, 1.1, TYRE)
        b.decal(bike, 1, 0.0, 1.0, 0.6, 1.0, (150, 20, 20), TAIL)
        _person(b, rng, -0.12 * length, 0.52, float(rng.uniform(0.85, 1.05)) * 0.95, seated=True)
    elif kind == "cone":
        body = b.part(0.0, 0.0, 0.05, 0.3, 0.3, height - 0.12, _jitter(rng, CONE, 10))
        b.part(0.0, 0.0, 0.0, length, width, 0.05, (40, 40, 40))
        for f in range(4):
            b.decal(body, f, 0.0, 1.0, 0.55, 0.72, BAND)
            b.decal(body, f, 0.0, 1.0, 0.3, 0.4, BAND)
    elif kind == "door":
        paint = _jitter(rng, _pick(rng, PAINT), 8)
        door = b.part(0.0, 0.0, 0.3, length, width, height - 0.3, paint)
        for f in (2, 3):
            b.decal(door, f, 0.1, 0.9, 0.62, 0.98, GLASS)
    elif kind == "debris":
        for _ in range(int(rng.integers(2, 4))):
            c = _jitter(rng, ((92, 76, 60), (80, 82, 86), (120, 110, 96))[int(rng.integers(3))], 12)
            b.part(rng.uniform(-0.3, 0.3) * length, rng.uniform(-0.3, 0.3) * width, 0.0,
                   rng.uniform(0.3, 0.6) * length, rng.uniform(0.3, 0.6) * width, rng.uniform(0.3, 1.0) * height, c)
    else:
        b.part(0.0, 0.0, 0.0, length, width, height, _jitter(rng, _pick(rng, PAINT), 10))
    return b.look()
