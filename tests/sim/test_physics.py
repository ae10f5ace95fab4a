"""Solid bodies on small hand-built scenes: a straight road, the ego and one obstacle."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.record import EventKind
from eta_bench.sim import actors as ac
from eta_bench.sim import roads
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.world import Leg, RouteSpec, World

LANE = ("a", "b", 0)
EGO_X0 = 10.0  # [m] the ego's centre at the start (route point s = 5, road x = 5 + 5)


def make(extra, v0=10.0, length=300.0) -> EtaEnv:
    def build(params, rng):
        w = World(roads.straight_road(length, 1, 0, 13.9), rng)
        w.background.enabled = False
        w.set_route([Leg(LANE, 5.0, length - 5.0)])
        w.spawn_ego(speed=v0, s=5.0)
        extra(w)
        return w

    env = EtaEnv(RouteSpec("t", "Test"), build)
    env.reset(seed=0)
    return env


def front(env) -> float:
    e = env.world.ego
    return float(e.position[0] + e.LENGTH / 2)


def overlap_x(env, actor) -> float:
    """How far [m] the ego's front reaches past the actor's rear (both along +x)."""
    return front(env) - float(actor.position[0] - actor.LENGTH / 2)


def drive_into(env, obstacle, ticks: int = 200, throttle: float = 0.0):
    """Hold the speed until the first contact, then `throttle` for `ticks` ticks. Returns the
    ego's front at the contact and the deepest overlap seen."""
    contact_front, deepest = None, -np.inf
    for _ in range(2000):
        env.tick([0.0, 0.0])
        deepest = max(deepest, overlap_x(env, obstacle))
        if env.physics.contacts:
            contact_front = front(env)
            break
    assert contact_front is not None, "no contact"
    for _ in range(ticks):
        env.tick([throttle, 0.0])
        deepest = max(deepest, overlap_x(env, obstacle))
    return contact_front, deepest


def test_ego_stops_at_a_parked_car_and_stays_there_under_full_throttle():
    env = make(lambda w: w.add_prop_on_lane("parked", LANE, 60.0))
    car = env.world.road.objects[0]
    x_car = car.position.copy()
    contact, deepest = drive_into(env, car, ticks=60, throttle=1.0)  # 3 s of full throttle
    assert env.world.ego.speed < 0.3
    assert abs(front(env) - contact) < 0.3
    assert deepest < 0.03  # never more than a few centimetres into the car
    assert np.array_equal(car.position, x_car)  # a parked car does not move
    log = env.episode_log("t")
    assert [e.kind for e in log.events] == [EventKind.COLLISION_VEHICLE]


def test_ego_stops_at_a_cone_line():
    def cones(w):
        for k in range(5):
            w.add_prop_on_lane("cone", LANE, 60.0 + 2.0 * k)

    env = make(cones)
    first = env.world.road.objects[0]
    contact, deepest = drive_into(env, first, ticks=60, throttle=1.0)
    assert abs(front(env) - contact) < 0.3
    assert deepest < 0.03
    assert all(np.allclose(c.position, [60.0 + 2.0 * k, 0.0])
               for k, c in enumerate(env.world.road.objects))
    assert [e.kind for e in env.monitor.events] == [EventKind.COLLISION_LAYOUT]


def test_debris_is_flat():
    env = make(lambda w: w.add_prop_on_lane("debris", LANE, 40.0, length=3.0, width=2.4))
    for _ in range(100):
        env.tick([0.0, 0.0])
    assert front(env) > 50.0 and env.world.ego.speed == pytest.approx(10.0)
    assert env.monitor.events == []


def test_a_car_hit_from_behind_is_pushed_and_the_ego_slowed():
    env = make(lambda w: w.add_car(LANE, 40.0, 4.0, target_speed=4.0), v0=12.0)
    car = env.world.road.vehicles[1]
    for _ in range(400):
        v_ego, v_car = env.world.ego.speed, car.speed
        env.tick([0.0, 0.0])
        if env.physics.contacts:
            break
    assert env.physics.contacts, "no contact"
    # An inelastic hit of equal masses: both near the common speed (12 + 4) / 2.
    assert env.world.ego.speed < v_ego - 2.0
    assert car.speed > v_car + 2.0
    assert env.world.ego.speed == pytest.approx(car.speed, abs=0.5)
    assert overlap_x(env, car) < 0.03
    assert [e.kind for e in env.monitor.events] == [EventKind.COLLISION_VEHICLE]


def test_a_hit_pedestrian_stops():
    def walker(w):
        p = w.layout.lane(LANE).position(40.0, 0.0)
        w.add_walker([p + np.array([0.0, -4.0]), p + np.array([0.0, 4.0])], 1.0, "pedestrian")

    env = make(walker, v0=8.0)
    ped = env.world.walkers[0]
    for _ in range(200):
        env.tick([0.0, 0.0])
        if ped.hit:
            break
    assert ped.hit
    where = ped.position.copy()
    for _ in range(40):
        env.tick([0.0, 0.0])
    assert ped.speed == 0.0 and np.array_equal(ped.position, where)
    # An 80 kg walker takes a little of a 1.5 t car's speed; the car drives on over it.
    assert 6.5 < env.world.ego.speed < 8.0
    assert [e.kind for e in env.monitor.events] == [EventKind.COLLISION_PEDESTRIAN]


def test_a_hand_braked_car_does_not_move():
    def braked(w):
        car = w.add_car(LANE, 40.0, 0.0, target_speed=0.0)
        car.hand_brake = True

    env = make(braked)
    car = env.world.road.vehicles[1]
    x0 = car.position.copy()
    drive_into(env, car, ticks=40, throttle=1.0)
    assert np.allclose(car.position, x0) and car.speed == 0.0


def test_no_contact_leaves_the_kinematic_motion_untouched():
    """A car passing close in the next lane: pymunk runs (near), nothing touches, and the ego
    moves exactly as highway-env moved it."""
    def build(params, rng):
        w = World(roads.straight_road(300.0, 2, 0, 13.9), rng)
        w.background.enabled = False
        w.set_route([Leg(LANE, 5.0, 295.0)])
        w.spawn_ego(speed=10.0, s=5.0)
        w.add_car(("a", "b", 1), 20.0, 5.0, target_speed=5.0)
        return w

    env = EtaEnv(RouteSpec("t", "Test"), build)
    env.reset(seed=0)
    for _ in range(60):
        env.tick([0.0, 0.0])
    e = env.world.ego
    assert e.position[0] == pytest.approx(EGO_X0 + 60 * 0.5) and e.position[1] == 0.0
    assert env.monitor.events == []


def test_solid_kinds():
    from eta_bench.sim.physics import is_fixed, is_solid
    w = World(roads.straight_road(100.0, 1), np.random.RandomState(0))
    assert not is_solid(w.add_prop("debris", (10.0, 0.0)))
    for kind in ("cone", "parked", "accident", "door"):
        p = w.add_prop(kind, (10.0, 0.0))
        assert is_solid(p) and is_fixed(p)
    walker = ac.Walker(np.array([[0.0, 0.0], [1.0, 0.0]]), 1.0, "bicycle")
    assert is_solid(walker) and not is_fixed(walker)
    walker.hit = True
    assert not is_solid(walker)  # knocked over
