"""Solid bodies: the ego's contacts with the actors near it, resolved by Chipmunk2D (pymunk).

highway-env moves every vehicle kinematically and lets the ego drive through everything. After
that step, `Physics.resolve` re-runs the tick's motion of the ego and of the solid actors near it
in a pymunk space: each body starts from its pose before the step with the velocity that carries
it to its kinematic pose, and Chipmunk's contact solver (inelastic, frictionless: momentum is
exchanged along the contact normal only) stops it where it touches. Bodies the ego touched take
the result; every other actor keeps its kinematic pose bit for bit.

- Static props (cones, parked and accident cars, doors) and hand-braked cars never move
  (infinite mass). Debris is flat, as in CARLA: no body, no contact.
- Traffic cars are dynamic (1.5 t): pushed, they take the velocity along their heading.
- Pedestrians and bicycles that are hit stop for good, and lie flat (no body) from then on.
- The ego's contacts are resolved here. Other pairs keep highway-env's contact test, which moves
  two overlapping bodies apart by the overlap, but not its momentum, which it leaves where it was
  (a shoved car slid on by the overlap each tick while its speed stayed 0, and the car that shoved
  it kept its speed): `exchange_momentum` gives them the inelastic exchange along the line of
  centres that the ego's contacts get. Neither depends on where the ego happens to be.

The broad phase keeps it cheap: only actors within a few metres of the ego become bodies, and
pymunk runs only on ticks where the ego's box (inflated by 2 cm) overlaps one of them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from eta_bench.record import DT
from eta_bench.sim import actors as ac

FLAT_KINDS = frozenset({"debris"})  # props painted on the road: no body
KNOCKED_DOWN_KINDS = frozenset({"pedestrian", "bicycle"})  # no body once hit
MASS = {"ego": 1500.0, "vehicle": 1500.0, "emergency": 3000.0, "pedestrian": 80.0,
        "bicycle": 100.0}  # [kg]; any other kind that moves: a car
REACH_MARGIN = 3.0  # [m] broad phase: relative motion one tick may bring (60 m/s)
CONTACT_MARGIN = 0.02  # [m] the ego's box grown by this decides whether pymunk runs
SUBSTEP_TRAVEL = 0.02  # [m] most relative travel per substep (the deepest first overlap)
MAX_SUBSTEPS = 50
SLOP = 0.005  # [m] overlap Chipmunk tolerates before pushing apart
PUSH_OUT = 0.3  # share of an overlap removed per substep
_EGO, _OTHER = 1, 2  # collision types and filter categories


@dataclass(frozen=True)
class Contact:
    """The ego touched `actor` during this tick."""

    actor: object
    ego_speed: float  # [m/s] the ego's speed before the contact was resolved


def is_solid(actor) -> bool:
    kind = ac.actor_kind(actor)
    if kind in FLAT_KINDS:
        return False
    if getattr(actor, "hit", False) and kind in KNOCKED_DOWN_KINDS:
        return False
    return True


def is_fixed(actor) -> bool:
    """Never moves: a static prop or a hand-braked car."""
    return isinstance(actor, ac.StaticProp) or bool(getattr(actor, "hand_brake", False))


def _mass(actor) -> float:
    """[kg]; infinite for what never moves."""
    if is_fixed(actor) or not isinstance(actor, ac.Vehicle):
        return math.inf
    return MASS.get(ac.actor_kind(actor), MASS["vehicle"])


def exchange_momentum(a, b) -> None:
    """Two traffic bodies that highway-env found touching: if they close on each other along the
    line of centres, the closing part of their velocities becomes a common one (an inelastic
    contact, frictionless: the parts across that line are kept), and each takes the result along
    its heading, as the ego's contacts do."""
    ma, mb = _mass(a), _mass(b)
    if math.isinf(ma) and math.isinf(mb):
        return
    d = np.asarray(b.position, dtype=float) - np.asarray(a.position, dtype=float)
    dist = float(np.hypot(d[0], d[1]))
    if dist < 1e-9:
        return
    n = d / dist
    va = float(getattr(a, "speed", 0.0)) * np.array([math.cos(a.heading), math.sin(a.heading)])
    vb = float(getattr(b, "speed", 0.0)) * np.array([math.cos(b.heading), math.sin(b.heading)])
    closing = float((va - vb) @ n)
    if closing <= 0.0:
        return
    # a's share of the closing speed it loses; b gains the rest (infinite mass: all or none)
    share_a = 1.0 if math.isinf(mb) else 0.0 if math.isinf(ma) else mb / (ma + mb)
    for car, v in ((a, va - share_a * closing * n), (b, vb + (1.0 - share_a) * closing * n)):
        if not math.isinf(_mass(car)):
            car.speed = max(0.0, float(v[0] * math.cos(car.heading) + v[1] * math.sin(car.heading)))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Physics:
    """One per route. `before()` before highway-env's step, `resolve()` after it; `contacts`
    then lists what the ego touched in that tick."""

    def __init__(self, world):
        self.world = world
        self.space = pymunk.Space()
        self.space.collision_slop = SLOP
        self.space.iterations = 10
        self.space.on_collision(_EGO, _OTHER, pre_solve=self._touch)
        self.contacts: list[Contact] = []
        self.steps = 0  # ticks on which pymunk ran (for the bench)
        self._bodies: dict[int, tuple] = {}  # id(actor) -> (actor, body, shape)
        self._near: list[tuple] = []  # (actor, x, y, heading) before the step
        self._ego_old: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._touched: dict[int, object] = {}
        self._shape_actor: dict[pymunk.Shape, object] = {}
        self._ego = None

    # --- per tick ---------------------------------------------------------------------------

    def before(self) -> None:
        """Remember the poses of the solid actors near the ego before the kinematic step."""
        ego = self.world.ego
        ex, ey = float(ego.position[0]), float(ego.position[1])
        self._ego_old = (ex, ey, float(ego.heading))
        own = ego.LENGTH + ego.WIDTH
        near = []
        for a in self.world.actors():
            x, y = float(a.position[0]), float(a.position[1])
            reach = (own + a.LENGTH + a.WIDTH) / 2 + REACH_MARGIN
            if abs(x - ex) < reach and abs(y - ey) < reach and is_solid(a):
                near.append((a, x, y, float(a.heading)))
        self._near = near

    def resolve(self) -> list[Contact]:
        """Resolve the ego's contacts of this tick; returns (and keeps) them."""
        self.contacts = []
        if not self._near:
            return self.contacts
        w, ego = self.world, self.world.ego
        if not any(self._overlaps(ego, a) for a, *_ in self._near):
            return self.contacts
        alive = {id(a) for a in w.actors()}
        near = [n for n in self._near if id(n[0]) in alive]
        ego_speed = float(ego.speed)
        ego_body = self._ego_body(ego)
        vmax = self._place(ego_body, ego, *self._ego_old)
        ego_v = ego_body.velocity
        keep = set()
        for a, x, y, h in near:
            body = self._body(a)
            keep.add(id(a))
            if body.body_type == pymunk.Body.DYNAMIC:
                v = self._place(body, a, x, y, h)
            else:  # where it is now (a builder may have moved it), at rest
                v, body.position, body.angle = 0.0, (x, y), h
            rel = math.hypot(ego_v.x - body.velocity.x, ego_v.y - body.velocity.y)
            vmax = max(vmax, rel, v)
        for k in [k for k in self._bodies if k not in keep]:
            self._drop(k)
        n = min(MAX_SUBSTEPS, max(2, math.ceil(vmax * DT / SUBSTEP_TRAVEL)))
        h = DT / n
        self.space.collision_bias = (1.0 - PUSH_OUT) ** (1.0 / h)
        self._touched = {}
        for _ in range(n):
            self.space.step(h)
        self.steps += 1
        if not self._touched:
            return self.contacts  # a near miss: the kinematic poses stand
        self._write_back(ego, ego_body)
        for a in self._touched.values():
            body = self._bodies[id(a)][1]
            if body.body_type == pymunk.Body.DYNAMIC:
                self._write_back(a, body)
            if isinstance(a, ac.Walker):
                a.hit = True
        self.contacts = [Contact(a, ego_speed) for a in self._touched.values()]
        return self.contacts

    @staticmethod
    def _overlaps(ego, a) -> bool:
        """Does the ego's box, grown by CONTACT_MARGIN, overlap the actor's? Bounding circles
        first: most near actors are not that near."""
        ex, ey = float(ego.position[0]), float(ego.position[1])
        d = math.hypot(float(a.position[0]) - ex, float(a.position[1]) - ey)
        if d > (math.hypot(ego.LENGTH, ego.WIDTH) + math.hypot(a.LENGTH, a.WIDTH)) / 2 + CONTACT_MARGIN:
            return False
        grown = ac.box_polygon(ego.position, ego.heading, ego.LENGTH + 2 * CONTACT_MARGIN,
                               ego.WIDTH + 2 * CONTACT_MARGIN)
        return ac.boxes_overlap(grown, ac.box_polygon(a.position, a.heading, a.LENGTH, a.WIDTH))

    # --- bodies -------------------------------------------------------------------------------

    def _touch(self, arbiter: pymunk.Arbiter, space, data) -> None:
        for s in arbiter.shapes:
            a = self._shape_actor.get(s)
            if a is not None:
                self._touched.setdefault(id(a), a)

    def _ego_body(self, ego) -> pymunk.Body:
        if self._ego is None or self._ego[0] is not ego:
            if self._ego is not None:
                self.space.remove(self._ego[1], self._ego[2])
            m = MASS["ego"]
            body = pymunk.Body(m, pymunk.moment_for_box(m, (ego.LENGTH, ego.WIDTH)))
            shape = pymunk.Poly.create_box(body, (ego.LENGTH, ego.WIDTH))
            shape.collision_type = _EGO
            shape.filter = pymunk.ShapeFilter(categories=_EGO)
            self.space.add(body, shape)
            self._ego = (ego, body, shape)
        return self._ego[1]

    def _body(self, a) -> pymunk.Body:
        got = self._bodies.get(id(a))
        if got is not None:
            if (got[1].body_type == pymunk.Body.KINEMATIC) == is_fixed(a):
                return got[1]
            self._drop(id(a))  # its hand brake was set or released
        kind = ac.actor_kind(a)
        if is_fixed(a):
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)  # infinite mass, zero velocity
            body.position = (float(a.position[0]), float(a.position[1]))
            body.angle = float(a.heading)
        else:
            m = MASS.get(kind, MASS["vehicle"])
            # Walkers follow their path and do not turn on contact.
            moment = math.inf if isinstance(a, ac.Walker) else pymunk.moment_for_box(
                m, (a.LENGTH, a.WIDTH))
            body = pymunk.Body(m, moment)
        shape = pymunk.Poly.create_box(body, (a.LENGTH, a.WIDTH))
        shape.collision_type = _OTHER
        shape.filter = pymunk.ShapeFilter(categories=_OTHER, mask=_EGO)
        self.space.add(body, shape)
        self._bodies[id(a)] = (a, body, shape)
        self._shape_actor[shape] = a
        return body

    def _drop(self, key: int) -> None:
        a, body, shape = self._bodies.pop(key)
        self._shape_actor.pop(shape, None)
        self.space.remove(body, shape)

    @staticmethod
    def _place(body: pymunk.Body, a, x: float, y: float, h: float) -> float:
        """Put the body at its pose before the step, moving at the velocity that takes it to
        the actor's kinematic pose in one tick. Returns that speed."""
        vx = (float(a.position[0]) - x) / DT
        vy = (float(a.position[1]) - y) / DT
        body.position = (x, y)
        body.angle = h
        body.velocity = (vx, vy)
        body.angular_velocity = _wrap(float(a.heading) - h) / DT
        return math.hypot(vx, vy)

    @staticmethod
    def _write_back(a, body: pymunk.Body) -> None:
        a.position = np.array([float(body.position.x), float(body.position.y)])
        if isinstance(a, ac.Walker):
            a.speed = 0.0  # stopped for good
            return
        a.heading = float(body.angle)
        c, s = math.cos(a.heading), math.sin(a.heading)
        a.speed = max(0.0, float(body.velocity.x) * c + float(body.velocity.y) * s)
        a.on_state_update()
