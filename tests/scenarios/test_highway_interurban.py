"""InterurbanActorFlow's geometry: the junction box holds the exit's crossing of the oncoming
lane, and the flow's source is far enough past the exit for its cars to be seen in time."""
from __future__ import annotations

import numpy as np

from eta_bench.scenarios.registry import get
from eta_bench.scenarios.types import highway
from eta_bench.sim.roads import LANE_WIDTH


def _world(seed: int):
    st = get("InterurbanActorFlow")
    p = st.resolve({})
    return st.builder(p, np.random.RandomState(seed))


def test_box_holds_the_crossing_and_the_source_is_far():
    for seed in range(4):
        w = _world(seed)
        jn = w.layout.junctions[0]
        onc = w.layout.lane(jn.approaches[3])  # the oncoming lane towards the exit
        pts = np.array(w.route.points)
        # Route points on the oncoming lane (within its half width of its centre line).
        lat = np.array([abs(onc.local_coordinates(q)[1]) for q in pts])
        s = np.array([onc.local_coordinates(q)[0] for q in pts])
        on = (lat < LANE_WIDTH / 2) & (s > 0.0) & (s < onc.length)
        assert on.any()
        inside = np.all(np.abs(pts[on] - jn.center) <= jn.radius, axis=1)
        assert inside.all(), f"seed {seed}: the crossing leaves the junction box"
        # The flow's source (the oncoming lane's start) lies at least SOURCE_PAST_EXIT past the
        # exit's start (the approach's end).
        exit_x = float(w.layout.lane(jn.approaches[1]).position(
            w.layout.lane(jn.approaches[1]).length, 0.0)[0])
        assert float(onc.position(0.0, 0.0)[0]) >= exit_x + highway.SOURCE_PAST_EXIT - 1e-6
