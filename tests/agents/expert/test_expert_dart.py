"""The DART expert: bursts perturb the control as their kind says, reproducibly per route, and
the collector keeps the frames whose labels the perturbations touched out of training."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.agents.expert import agent as expert_agent
from eta_bench.agents.expert.dart import LABEL_CLEAN_S, DartExpert
from eta_bench.data.collect import bursts, drive_route, label_ok
from eta_bench.record import DT
from eta_bench.scenarios.suites import load_suite

ROUTE = "0046"  # smoke: HardBreakRoute, the expert slows for a braking leader


@pytest.fixture(scope="module")
def drive(request):
    """Drive the smoke route with the DART expert, recording the plain expert's control of each
    tick (what the plan said) beside the one returned."""
    planned, returned, kinds = [], [], []
    plain_act = expert_agent.ExpertAgent.act

    class Recording(DartExpert):
        def act(self, obs):
            out = super().act(obs)
            returned.append(np.array(out))
            kinds.append(self._record.get("perturbation") if self.perturbed else None)
            return out

    mp = pytest.MonkeyPatch()

    def spy(self, obs):
        c = plain_act(self, obs)
        planned.append(np.array(c, dtype=float))
        return c

    mp.setattr(expert_agent.ExpertAgent, "act", spy)
    route = load_suite("smoke").select([ROUTE]).routes[0]
    try:
        arrays, meta = drive_route(Recording(), route)
    finally:
        mp.undo()
    return arrays, meta, np.array(planned), np.array(returned), kinds


def test_bursts_change_the_control_as_their_kind_says_and_only_then(drive):
    _, meta, planned, returned, kinds = drive
    assert len(planned) == len(returned) == len(kinds) > 100
    seen = {k for k in kinds if k}
    assert seen, "no burst on the route"
    for p, r, k in zip(planned, returned, kinds):
        p = np.clip(p, -1, 1)
        if k is None:
            np.testing.assert_allclose(r, p)
        elif k == "steer":
            assert r[0] == pytest.approx(p[0]) and abs(r[1] - p[1]) > 0.03 or abs(r[1]) == 1.0
        elif k == "blind":
            assert r[0] >= p[0] and r[0] >= 0.1 - 1e-9 and r[1] == pytest.approx(p[1])
        else:
            assert k == "brake" and r[0] <= -0.3 + 1e-9 and r[1] == pytest.approx(p[1])
    assert meta["perturbed_ticks"] == sum(k is not None for k in kinds)


def test_the_same_route_gets_the_same_bursts():
    route = load_suite("smoke").select([ROUTE]).routes[0]
    a = drive_route(DartExpert(), route)[1]["bursts"]
    b = drive_route(DartExpert(), route)[1]["bursts"]
    assert a == b and len(a) >= 2


def test_frames_whose_next_seconds_hold_a_burst_do_not_train(drive):
    arrays, meta, _, _, kinds = drive
    perturbed = np.array([k is not None for k in kinds])
    assert meta["bursts"] == bursts(perturbed)
    span = int(round(LABEL_CLEAN_S / DT))
    for t, ok in zip(arrays["tick"], arrays["label_ok"]):
        touched = perturbed[t:t + span + 1].any()
        after_contact = meta["contact_tick"] is not None and t + span >= meta["contact_tick"]
        assert bool(ok) == (not touched and not after_contact)
    assert 0 < arrays["label_ok"].sum() < len(arrays["label_ok"])


def test_label_ok_by_hand():
    ticks = np.arange(0, 300, 2)
    perturbed = np.zeros(300, bool)
    perturbed[100:110] = True  # a burst, ticks 100-109
    ok = label_ok(ticks, perturbed, contact_tick=250, clean_s=1.0)  # 20 ticks
    bad = {int(t) for t, o in zip(ticks, ok) if not o}
    assert bad == set(range(80, 110, 2)) | set(range(230, 300, 2))
    assert bursts(perturbed) == [[100, 109]]
    assert label_ok(ticks, np.zeros(300, bool), None).all()
