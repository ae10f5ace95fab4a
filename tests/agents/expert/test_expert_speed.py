"""Longitudinal layer: IDM, stopping speeds, hazard caps, stop-sign memory, leaders."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import snapshot_of
from test_expert_forecast import actor

from eta_bench.agents.expert import speed
from eta_bench.agents.expert.config import EGO_L
from eta_bench.agents.expert.forecast import actors_near, stop_speed
from eta_bench.agents.expert.route import RoutePlan


def test_idm_known_answers(cfg):
    # Free road at the desired speed: no acceleration.
    assert speed.idm(cfg, 10.0, 10.0, 1e6, 0.0, 0.0, 0.0) == pytest.approx(0.0, abs=1e-9)
    # Standing, free road: full acceleration a.
    assert speed.idm(cfg, 0.0, 10.0, 1e6, 0.0, 0.0, 0.0) == pytest.approx(cfg.idm_acc)
    # Standing at exactly the standstill gap behind a standing leader: a (1 - 0 - 1) = 0.
    assert speed.idm(cfg, 0.0, 10.0, 4.0, 0.0, 4.0, 1.0) == pytest.approx(0.0, abs=1e-9)
    # At 10 m/s, 20 m behind a standing leader: s* = 4 + 10 + 100 / (2 sqrt(a b)).
    s_star = 4.0 + 10.0 * 1.0 + 10.0 * 10.0 / (2 * np.sqrt(cfg.idm_acc * cfg.idm_decel))
    want = cfg.idm_acc * (1 - (10 / 12) ** cfg.idm_delta - (s_star / 20.0) ** 2)
    assert speed.idm(cfg, 10.0, 12.0, 20.0, 0.0, 4.0, 1.0) == pytest.approx(want)


def test_stop_speed_stops_within_the_room():
    for room in (0.5, 5.0, 30.0):
        v = stop_speed(room, 4.0, 0.3)
        assert v * 0.3 + v * v / (2 * 4.0) == pytest.approx(room)
    assert stop_speed(-3.0, 4.0, 0.3) == 0.0


def test_hazard_cap_takes_the_nearest_and_keeps_a_floor(cfg):
    s_e = 0.0
    far = (40.0, 0.3, "pedestrian", 7)
    near = (12.0, 0.3, "pedestrian", 8)
    v, why = speed.hazard_cap(cfg, [far, near], s_e)
    room = 12.0 - 0.3 - 2.5 - cfg.walker_margin
    assert v == pytest.approx(max(stop_speed(room, cfg.walker_decel, cfg.walker_reaction),
                                  cfg.walker_min_speed))
    assert why == "kerb:pedestrian:8"
    v, _ = speed.hazard_cap(cfg, [(3.0, 0.3, "pedestrian", 8)], s_e)
    assert v == cfg.walker_min_speed
    v, why = speed.hazard_cap(cfg, [(3.0, 0.0, "vehicle", 9)], s_e)
    assert v == cfg.cut_in_min_speed and why.startswith("cut_in")
    assert speed.hazard_cap(cfg, [], s_e) is None


def test_stop_sign_is_served_after_standing(cfg):
    snap = snapshot_of("VanillaNonSignalizedTurnEncounterStopsign", {"turn": "straight"})
    plan = RoutePlan(cfg, snap)
    (i, s_line), = plan.signs
    mem = speed.SignMemory()
    front = s_line - 1.0
    ticks = 0
    while mem.sign_limits(cfg, plan, front, 0.0, 5.0, 0.05):
        ticks += 1
        assert ticks < 100
    assert ticks * 0.05 >= 1.25 and i in mem.stop_done
    assert not mem.pending_before(plan, s_line + 5.0)
    # Moving past the line without standing does not serve it.
    mem = speed.SignMemory()
    for _ in range(50):
        assert mem.sign_limits(cfg, plan, front, 3.0, 5.0, 0.05)
    assert mem.pending_before(plan, s_line + 5.0)


def test_leaders_on_the_path(cfg):
    snap = snapshot_of("HardBreakRoute")
    plan = RoutePlan(cfg, snap)
    acts = actors_near(snap, snap.ego.position, 80.0)
    lead = speed.leaders(cfg, plan, acts, plan.base, 0.0)
    assert lead, "the lead car is on the path"
    gap, vl, i, static = min(lead)
    a = acts.states[i]
    assert gap == pytest.approx(plan.project(a.position[None], plan.base, 0.0)[0][0]
                                - a.length / 2 - 2.5, abs=0.2)
    assert not static and vl == pytest.approx(a.speed, abs=0.1)


def test_a_walker_crossing_ahead_leads_only_while_it_blocks_the_path(cfg):
    """A bicycle crossing the path that has left it before the ego gets there is no leader;
    one the ego reaches while it is still on the path is."""
    snap = snapshot_of("HardBreakRoute")
    snap = dataclasses.replace(snap, actors=())
    plan = RoutePlan(cfg, snap)
    k = plan.index(30.0)
    across = plan.right[k]
    h = float(np.arctan2(across[1], across[0]))
    bike = actor(*plan.base[k], heading=h, speed=6.0, kind="bicycle", length=1.8, width=0.6)
    acts = actors_near(dataclasses.replace(snap, actors=(bike,)), snap.ego.position, 80.0)
    assert speed.leaders(cfg, plan, acts, plan.base, 0.0, 8.0) == []  # gone in 0.3 s, ego in 3 s
    assert len(speed.leaders(cfg, plan, acts, plan.base, 25.0, 8.0)) == 1  # the ego is there
    assert len(speed.leaders(cfg, plan, acts, plan.base, 0.0, 0.0)) == 1  # standing: it leads


def test_a_red_light_holds_an_ego_whose_front_has_passed_its_line_but_not_its_rear(cfg):
    """Bench2Drive judges a red light by the ego's rear crossing the line: an ego waiting in
    the box on green with its rear short of the line stands on red; once its rear is past, or
    where it cannot stop short at REAR_DECEL, the light no longer holds it."""
    snap = snapshot_of("VanillaSignalizedTurnEncounterRedLight", {"turn": "right"})
    plan = RoutePlan(cfg, snap)
    (lid, s_line), = plan.lights
    red = dataclasses.replace(snap, lights=tuple(dataclasses.replace(tl, state="red")
                                                 for tl in snap.lights))
    green = dataclasses.replace(red, lights=tuple(dataclasses.replace(tl, state="green")
                                                  for tl in red.lights))

    def limits(s, front, v):
        return speed.SignMemory().light_limits(cfg, plan, s, front, v, 6.0, 0.05)

    front = s_line + 2.0  # rear 3 m short of the line
    (a, why), = limits(red, front, 1.0)
    room = EGO_L - 2.0 - speed.REAR_MARGIN
    assert why == "light:red" and a <= -1.0 * 1.0 / (2 * room)
    (a0, _), = limits(red, front, 0.0)
    assert a0 < 0.0  # standing, it stays
    assert limits(green, front, 1.0) == []
    assert limits(red, s_line + EGO_L + 0.1, 1.0) == []  # rear past the line
    v_fast = np.sqrt(2 * speed.REAR_DECEL * room) + 0.5
    assert limits(red, front, v_fast) == []  # cannot stop short: it goes on
    # Short of the line the light holds it as before.
    (a1, _), = limits(red, s_line - 3.0, 1.0)
    assert a1 < speed.idm(cfg, 1.0, 6.0, 100.0, 0.0, 1.0, 0.1)
