"""Road layouts ("towns") built as highway-env lane graphs, with their drawable ground."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

from eta_bench.sim import scene as sc

LANE_WIDTH = 3.5  # [m]
SHOULDER = 2.0  # [m] paved shoulder drawn beside the outer lanes
MARK_W = 0.15  # [m] lane-marking width
DASH_ON, DASH_OFF = 3.0, 6.0  # [m] dashed marking pattern

LaneIndex = tuple[str, str, int]
C, S, N = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE


@dataclass
class Junction:
    """An intersection: its centre, the connector lanes through it and each approach's stop line."""

    center: np.ndarray  # [m]
    radius: float  # [m] half size of the box
    approaches: dict[int, LaneIndex]  # arm -> incoming lane ending at the junction edge
    exits: dict[int, LaneIndex]  # arm -> outgoing lane starting at the junction edge
    connectors: dict[tuple[int, int], LaneIndex]  # (from arm, to arm) -> lane inside the box
    major_arms: tuple[int, ...] = ()  # arms with priority (unsignalised junctions)


@dataclass
class Layout:
    """A road network plus what the camera draws of it."""

    name: str
    network: RoadNetwork
    ground: list[sc.GroundPolygon] = field(default_factory=list)
    junctions: list[Junction] = field(default_factory=list)
    # Extra lanes that count as "route lanes" for any route on this layout (parking strips...).
    notes: dict = field(default_factory=dict)

    def lane(self, index: LaneIndex) -> AbstractLane:
        return self.network.get_lane(index)


def _sample(lane: AbstractLane, step: float = 2.0) -> np.ndarray:
    n = max(2, int(np.ceil(lane.length / step)) + 1)
    return np.linspace(0.0, lane.length, n)


def _strip(lane: AbstractLane, s: np.ndarray, lat0: float, lat1: float) -> np.ndarray:
    """Polygon of the band between two lateral offsets over the longitudinal samples s."""
    left = np.array([lane.position(si, lat0) for si in s])
    right = np.array([lane.position(si, lat1) for si in s])
    return np.vstack([left, right[::-1]])


class _Builder:
    """Adds lanes to a network and the matching ground polygons."""

    def __init__(self, name: str):
        self.layout = Layout(name=name, network=RoadNetwork())

    def add(self, a: str, b: str, lane: AbstractLane, shoulder: tuple[bool, bool] = (False, False),
            draw_marks: bool = True) -> LaneIndex:
        net = self.layout.network
        net.add_lane(a, b, lane)
        idx = (a, b, len(net.graph[a][b]) - 1)
        s = _sample(lane, 2.0 if isinstance(lane, CircularLane) else max(lane.length / 4, 2.0))
        w = lane.width_at(0)
        g = self.layout.ground
        g.append(sc.GroundPolygon(_strip(lane, s, -w / 2, w / 2), sc.COLOR_ROAD, sc.LAYER_ROAD))
        for side, on in zip((-1, 1), shoulder):
            if on:
                g.append(sc.GroundPolygon(_strip(lane, s, side * w / 2, side * (w / 2 + SHOULDER)),
                                          sc.COLOR_SHOULDER, sc.LAYER_SHOULDER))
        if draw_marks:
            for side, kind in zip((-1, 1), lane.line_types):
                self._marking(lane, side * w / 2, kind)
        return idx

    def _marking(self, lane: AbstractLane, lat: float, kind) -> None:
        g = self.layout.ground
        if kind == C:
            s = _sample(lane, 2.0 if isinstance(lane, CircularLane) else lane.length)
            g.append(sc.GroundPolygon(_strip(lane, s, lat - MARK_W / 2, lat + MARK_W / 2),
                                      sc.COLOR_MARKING, sc.LAYER_MARKING))
        elif kind == S:
            s0 = 0.0
            while s0 < lane.length:
                s1 = min(s0 + DASH_ON, lane.length)
                g.append(sc.GroundPolygon(
                    _strip(lane, np.array([s0, s1]), lat - MARK_W / 2, lat + MARK_W / 2),
                    sc.COLOR_MARKING, sc.LAYER_MARKING))
                s0 += DASH_ON + DASH_OFF

    def centre_line(self, lane: AbstractLane, lat: float) -> None:
        """Double yellow line between directions."""
        s = _sample(lane, 2.0 if isinstance(lane, CircularLane) else lane.length)
        self.layout.ground.append(sc.GroundPolygon(
            _strip(lane, s, lat - 0.25, lat + 0.25), sc.COLOR_MARKING_YELLOW, sc.LAYER_MARKING))

    def stop_line(self, lane: AbstractLane, s: float) -> None:
        w = lane.width_at(s)
        pts = np.array([lane.position(s - 0.4, -w / 2), lane.position(s - 0.4, w / 2),
                        lane.position(s, w / 2), lane.position(s, -w / 2)])
        self.layout.ground.append(sc.GroundPolygon(pts, sc.COLOR_STOP_LINE, sc.LAYER_STOP_LINE))


def straight_road(length: float, n_fwd: int, n_back: int = 0, speed_limit: float = 13.9,
                  parking: bool = False, name: str = "straight") -> Layout:
    """A straight road along +x from x=0: forward lanes "a"->"b" (lane 0 next to the centre,
    higher ids to the right), oncoming lanes "b"->"a", optional parking strip "pa"->"pb" on the right."""
    bl = _Builder(name)
    w = LANE_WIDTH
    for i in range(n_fwd):
        lines = (C if (i == 0 and n_back == 0) else (N if i == 0 else S),
                 C if i == n_fwd - 1 else N)
        lane = StraightLane([0, i * w], [length, i * w], width=w, line_types=lines,
                            speed_limit=speed_limit)
        bl.add("a", "b", lane, shoulder=(i == 0 and n_back == 0, i == n_fwd - 1 and not parking))
    for j in range(n_back):
        y = -(j + 1) * w
        lines = (N if j == 0 else S, C if j == n_back - 1 else N)
        lane = StraightLane([length, y], [0, y], width=w, line_types=lines, speed_limit=speed_limit)
        bl.add("b", "a", lane, shoulder=(False, j == n_back - 1))
    if n_back:
        bl.centre_line(bl.layout.lane(("a", "b", 0)), -w / 2)
    if parking:
        y = n_fwd * w
        lane = StraightLane([0, y], [length, y], width=w * 0.8, line_types=(N, C),
                            speed_limit=speed_limit)
        bl.add("pa", "pb", lane, shoulder=(False, True), draw_marks=False)
        bl.layout.notes["parking"] = ("pa", "pb", 0)
    bl.layout.notes.update(length=length, n_fwd=n_fwd, n_back=n_back)
    return bl.layout


def merge_road(main_length: float, merge_at: float, ramp_length: float, n_main: int = 2,
               speed_limit: float = 22.0, ramp_angle_deg: float = 12.0, accel_len: float = 70.0,
               name: str = "merge") -> Layout:
    """A main road "m0"->"m1"->"m2" (n_main lanes along +x, lane 0 on the left) and an on-ramp
    "r0"->"m1" joining from the right into an acceleration lane, lane n_main of "m1"->"m2",
    which ends `accel_len` after the merge point: ramp traffic must move into lane n_main - 1."""
    bl = _Builder(name)
    w = LANE_WIDTH
    for i in range(n_main):
        lines_a = (C if i == 0 else S, C if i == n_main - 1 else N)
        lines_b = (C if i == 0 else S, S if i == n_main - 1 else N)
        bl.add("m0", "m1", StraightLane([0, i * w], [merge_at, i * w], width=w,
                                        line_types=lines_a, speed_limit=speed_limit),
               shoulder=(i == 0, i == n_main - 1))
        bl.add("m1", "m2", StraightLane([merge_at, i * w], [main_length, i * w], width=w,
                                        line_types=(lines_b if i == n_main - 1 else lines_a),
                                        speed_limit=speed_limit),
               shoulder=(i == 0, False))
    y = n_main * w
    acc = StraightLane([merge_at, y], [merge_at + accel_len, y], width=w, line_types=(N, C),
                       speed_limit=speed_limit)
    bl.add("m1", "m2", acc, shoulder=(False, True))
    ang = np.radians(ramp_angle_deg)
    start = np.array([merge_at - ramp_length * np.cos(ang), y + ramp_length * np.sin(ang)])
    bl.add("r0", "m1", StraightLane(start, [merge_at, y], width=w, line_types=(C, C),
                                    speed_limit=speed_limit), shoulder=(False, True))
    # Beyond the acceleration lane the main road carries on with its right shoulder.
    bl.layout.ground.append(sc.GroundPolygon(
        _strip(bl.layout.lane(("m1", "m2", n_main - 1)),
               np.array([accel_len, main_length - merge_at]), w / 2, w / 2 + SHOULDER),
        sc.COLOR_SHOULDER, sc.LAYER_SHOULDER))
    bl.layout.notes.update(merge_at=merge_at, accel_end=merge_at + accel_len, n_main=n_main,
                           main_length=main_length)
    return bl.layout


def exit_road(length: float, exit_at: float, n_main: int = 3, speed_limit: float = 22.0,
              name: str = "exit") -> Layout:
    """A main road "e0"->"e1"->"e2" along +x and an exit lane "e1"->"x1" diverging to the right
    at x = exit_at (a 40 m deceleration lane, then an arc away from the road)."""
    bl = _Builder(name)
    w = LANE_WIDTH
    for i in range(n_main):
        lines = (C if i == 0 else S, C if i == n_main - 1 else N)
        bl.add("e0", "e1", StraightLane([0, i * w], [exit_at, i * w], width=w, line_types=lines,
                                        speed_limit=speed_limit), shoulder=(i == 0, False))
        bl.add("e1", "e2", StraightLane([exit_at, i * w], [length, i * w], width=w,
                                        line_types=lines, speed_limit=speed_limit),
               shoulder=(i == 0, i == n_main - 1))
    y = n_main * w
    dec = StraightLane([exit_at - 40, y], [exit_at, y], width=w, line_types=(S, C),
                       speed_limit=speed_limit)
    bl.add("e0", "x0", dec, shoulder=(False, True))
    r = 60.0
    arc = CircularLane([exit_at, y + r], r, -np.pi / 2, -np.pi / 2 + np.radians(50),
                       clockwise=True, width=w, line_types=(C, C), speed_limit=speed_limit)
    bl.add("x0", "x1", arc, shoulder=(False, True))
    end = arc.position(arc.length, 0)
    heading = arc.heading_at(arc.length)
    tail = StraightLane(end, end + 80 * np.array([np.cos(heading), np.sin(heading)]), width=w,
                        line_types=(C, C), speed_limit=speed_limit)
    bl.add("x1", "x2", tail, shoulder=(True, True))
    bl.layout.notes.update(exit_at=exit_at, n_main=n_main, length=length)
    return bl.layout


ARM_YAW = {0: np.pi, 1: -np.pi / 2, 2: 0.0, 3: np.pi / 2}  # direction pointing INTO the junction


def junction(arm_length: float = 80.0, arms: tuple[int, ...] = (0, 1, 2, 3),
             speed_limit: float = 11.0, major_arms: tuple[int, ...] = (),
             name: str = "junction", approach_lengths: dict[int, float] | None = None,
             exit_lengths: dict[int, float] | None = None) -> Layout:
    """A four-way (or three-way) crossing of two-lane roads centred at the origin.

    Arm k lies at compass angle ARM_YAW: 0 = east (+x), 1 = south (+y), 2 = west, 3 = north.
    Incoming lane of arm k: "o{k}"->"i{k}" ending at the box edge; outgoing lane "x{k}"->"q{k}";
    connectors "i{k}"->"x{m}" (right-hand traffic: right turns are tight arcs, left turns wide).
    approach_lengths / exit_lengths: per-arm lane lengths [m] where they differ from arm_length
    (a flow's source and sink lie at the far ends of its lanes).
    """
    bl = _Builder(name)
    w = LANE_WIDTH
    half = 2 * w  # [m] half size of the box: 2 lanes per road
    approaches, exits, connectors = {}, {}, {}
    for k in arms:
        into = ARM_YAW[k]  # heading of incoming traffic
        d = np.array([np.cos(into), np.sin(into)])
        right = np.array([-d[1], d[0]])
        # Incoming lane is on the right of the road centreline (y to the right of heading).
        p_end = -d * half + right * (w / 2)
        p_start = p_end - d * (approach_lengths or {}).get(k, arm_length)
        lane = StraightLane(p_start, p_end, width=w, line_types=(N, C), speed_limit=speed_limit,
                            priority=1 if k in major_arms else 0)
        approaches[k] = bl.add(f"o{k}", f"i{k}", lane, shoulder=(False, True))
        bl.centre_line(lane, -w / 2)
        # Outgoing lane of arm k: heading out of the junction (-d), on its right side.
        q_start = -d * half - right * (w / 2)
        q_end = q_start - d * (exit_lengths or {}).get(k, arm_length)
        out = StraightLane(q_start, q_end, width=w, line_types=(N, C), speed_limit=speed_limit,
                           priority=1 if k in major_arms else 0)
        exits[k] = bl.add(f"x{k}", f"q{k}", out, shoulder=(False, True))
    # Box surface.
    bl.layout.ground.append(sc.GroundPolygon(
        np.array([[-half, -half], [half, -half], [half, half], [-half, half]]),
        sc.COLOR_ROAD, sc.LAYER_ROAD))
    for k in arms:
        a = bl.layout.lane(approaches[k])
        for m in arms:
            if m == k:
                continue
            b = bl.layout.lane(exits[m])
            p0, h0 = a.position(a.length, 0), a.heading_at(a.length)
            p1, h1 = b.position(0, 0), b.heading_at(0)
            turn = _wrap(h1 - h0)
            prio = 1 if (k in major_arms) else 0
            if abs(turn) < 1e-6:
                lane = StraightLane(p0, p1, width=w, line_types=(N, N), speed_limit=speed_limit,
                                    priority=prio)
            elif abs(abs(turn) - np.pi) < 1e-6:
                continue  # no U-turns
            else:
                lane = _arc(p0, h0, p1, turn, w, speed_limit, prio)
            connectors[(k, m)] = bl.add(f"i{k}", f"x{m}", lane, draw_marks=False)
    jn = Junction(center=np.zeros(2), radius=half, approaches=approaches, exits=exits,
                  connectors=connectors, major_arms=tuple(major_arms))
    bl.layout.junctions.append(jn)
    bl.layout.notes.update(arm_length=arm_length, arms=tuple(arms))
    return bl.layout


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def _arc(p0: np.ndarray, h0: float, p1: np.ndarray, turn: float, w: float, speed_limit: float,
         priority: int) -> CircularLane:
    """A quarter circle from p0 (heading h0) to p1 turning by +-90 degrees."""
    d0 = np.array([np.cos(h0), np.sin(h0)])
    right = np.array([-d0[1], d0[0]])
    side = 1.0 if turn > 0 else -1.0  # +1: clockwise seen from above = a right turn here
    radius = abs(np.dot(p1 - p0, right))
    center = p0 + side * right * radius
    start_phase = np.arctan2(*(p0 - center)[::-1])
    return CircularLane(center, radius, start_phase, start_phase + side * np.pi / 2,
                        clockwise=side > 0, width=w, line_types=(N, N), speed_limit=speed_limit,
                        priority=priority)


def continue_lane(layout: Layout, lane_index: LaneIndex, to_node: str, length: float) -> LaneIndex:
    """A straight lane carrying on from the end of a lane, as the edge (its end node) -> to_node:
    traffic routed to the end of the first lane leaves the world there (a flow's sink) while a
    route may go on."""
    lane = layout.lane(lane_index)
    end, h = lane.position(lane.length, 0), lane.heading_at(lane.length)
    nxt = StraightLane(end, end + length * np.array([np.cos(h), np.sin(h)]), width=lane.width_at(0),
                       line_types=lane.line_types, speed_limit=lane.speed_limit,
                       priority=lane.priority)
    return _BuilderView(layout).add(lane_index[1], to_node, nxt, shoulder=(False, True))


def left_exit_road(length: float, exit_at: float, speed_limit: float = 22.0,
                   exit_angle_deg: float = 35.0, exit_radius: float = 30.0,
                   exit_length: float = 60.0, name: str = "interurban") -> Layout:
    """A two-way interurban road along +x with one lane each way and a road leaving it to the
    left at x = exit_at, across the oncoming lane.

    Forward lane "a"->"j" (to the exit) -> "j"->"b"; oncoming lane "b"->"k" -> "k"->"a" (split
    abreast of the exit); the exit: an arc "j"->"l" turning left by exit_angle_deg, then a
    straight "l"->"e". One Junction: arm 1 the forward approach, arm 3 the oncoming one, arm 2
    the exit road (connector (1, 2) the arc)."""
    bl = _Builder(name)
    w = LANE_WIDTH
    fwd_in = bl.add("a", "j", StraightLane([0, 0], [exit_at, 0], width=w, line_types=(N, C),
                                           speed_limit=speed_limit), shoulder=(False, True))
    fwd_out = bl.add("j", "b", StraightLane([exit_at, 0], [length, 0], width=w, line_types=(N, C),
                                            speed_limit=speed_limit), shoulder=(False, True))
    onc_in = bl.add("b", "k", StraightLane([length, -w], [exit_at, -w], width=w,
                                           line_types=(N, C), speed_limit=speed_limit),
                    shoulder=(False, True))
    onc_out = bl.add("k", "a", StraightLane([exit_at, -w], [0, -w], width=w, line_types=(N, C),
                                            speed_limit=speed_limit), shoulder=(False, True))
    for lane in (fwd_in, fwd_out):
        bl.centre_line(bl.layout.lane(lane), -w / 2)
    ang = np.radians(exit_angle_deg)
    # A left turn in this frame (y to the right of x): the heading decreases, the centre of the
    # arc lies on the left (-y) of the forward lane.
    arc = CircularLane([exit_at, -exit_radius], exit_radius, np.pi / 2, np.pi / 2 - ang,
                       clockwise=False, width=w, line_types=(N, N), speed_limit=speed_limit)
    arc_i = bl.add("j", "l", arc, shoulder=(False, False), draw_marks=False)
    end, h = arc.position(arc.length, 0), arc.heading_at(arc.length)
    tail = StraightLane(end, end + exit_length * np.array([np.cos(h), np.sin(h)]), width=w,
                        line_types=(C, C), speed_limit=speed_limit)
    tail_i = bl.add("l", "e", tail, shoulder=(True, True))
    jn = Junction(center=np.array([exit_at, -w / 2]), radius=w, approaches={1: fwd_in, 3: onc_in},
                  exits={3: fwd_out, 1: onc_out, 2: tail_i}, connectors={(1, 2): arc_i})
    bl.layout.junctions.append(jn)
    bl.layout.notes.update(length=length, exit_at=exit_at)
    return bl.layout


def add_stop_line(layout: Layout, lane_index: LaneIndex, s: float) -> None:
    """Draw a stop line across a lane at longitudinal s."""
    _Builder.stop_line(_BuilderView(layout), layout.lane(lane_index), s)


class _BuilderView(_Builder):
    def __init__(self, layout: Layout):  # noqa: D401 - reuse drawing helpers on a finished layout
        self.layout = layout
