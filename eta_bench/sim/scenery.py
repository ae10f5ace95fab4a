"""The world beside the road: kerbs, pavements, buildings, trees, lamps, signs, rails, surface wear.

Built once per route from the layout's ground and the route seed (the same seed gives the same
street), and drawn by the camera through the same projection as everything else. Placement works
on a 0.5 m occupancy grid of the paved surface: pavements and kerbs are its outlines grown
outwards, objects stand along the outline of the grown surface, never on a lane, and dead ends of
the road are extended past the view so that nothing stands across a lane's end.
Urban layouts (speed limits below 20 m/s) get kerbs, pavements, buildings, street trees and lamps;
highways get guard rails, verges, trees and gantry signs.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from eta_bench.sim import appearance as ap
from eta_bench.sim import scene as sc

GRID = 0.5  # [m] cell of the occupancy grid
PAVEMENT_W = 3.0  # [m]
KERB_W = 0.3  # [m]
HIGHWAY_SPEED = 20.0  # [m/s] lanes this fast or faster make a highway

LAYER_GRASS_PATCH = -3
LAYER_PAVEMENT = -2
LAYER_KERB = -1

COLOR_PAVEMENT = (150, 146, 138)
COLOR_KERB = (188, 185, 178)
COLOR_VERGE = (112, 106, 92)
GRASS = ((62, 100, 52), (78, 116, 60), (92, 104, 58), (104, 96, 70), (58, 90, 56))
ROAD_PATCH = ((70, 70, 74), (92, 92, 95), (64, 64, 68), (86, 84, 82))
PUDDLE = (108, 116, 130)
FACADE = ((150, 80, 62), (190, 176, 150), (128, 128, 126), (214, 210, 200), (112, 92, 76),
          (86, 110, 130), (170, 160, 140), (200, 190, 170), (96, 96, 104))
FOLIAGE = ((50, 92, 40), (66, 104, 46), (40, 76, 38), (84, 110, 52), (58, 84, 34))
TRUNK = (84, 62, 44)
METAL = (150, 152, 156)
POLE = (104, 106, 110)


@dataclass
class Scenery:
    """Ground polygons and solids (upright boxes with face colours and decals) of one route."""

    ground: list[sc.GroundPolygon] = field(default_factory=list)
    rows: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))  # x, y, z0, L, W, H, yaw
    albedo: np.ndarray = field(default_factory=lambda: np.zeros((0, 6, 3)))
    entity: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))  # object of each row
    radius: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [m] of each row's object
    decal_row: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    decal_face: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    decal_uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    decal_albedo: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    decal_role: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))


class _Solids:
    def __init__(self):
        self.rows, self.alb, self.ent, self.rad, self.dec = [], [], [], [], []
        self.n_ent = 0

    def begin(self) -> None:
        self.n_ent += 1
        self._first = len(self.rows)

    def box(self, x, y, z0, l, w, h, yaw, color, top=None, sides=None) -> int:
        c = np.array(color, float)
        faces = np.repeat(c[None], 6, axis=0)
        if sides is not None:
            faces[:4] = sides
        if top is not None:
            faces[4] = top
        faces[5] = c * 0.5
        self.rows.append((x, y, z0, l, w, h, yaw))
        self.alb.append(faces)
        self.ent.append(self.n_ent - 1)
        return len(self.rows) - 1

    def decal(self, row, face, u0, u1, v0, v1, color, role=ap.PLAIN) -> None:
        self.dec.append((row, face, (u0, u1, v0, v1), color, role))

    def end(self, radius: float) -> None:
        self.rad += [radius] * (len(self.rows) - self._first)

    def scenery(self, ground: list) -> Scenery:
        d = self.dec
        return Scenery(ground, np.array(self.rows, float).reshape(-1, 7), np.array(self.alb, float).reshape(-1, 6, 3),
                       np.array(self.ent, np.intp), np.array(self.rad, float),
                       np.array([x[0] for x in d], np.intp), np.array([x[1] for x in d], np.intp),
                       np.array([x[2] for x in d], float).reshape(-1, 4),
                       np.array([x[3] for x in d], float).reshape(-1, 3), np.array([x[4] for x in d], np.intp))


class _Grid:
    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.lo = lo
        self.shape = (int(np.ceil((hi[1] - lo[1]) / GRID)) + 1, int(np.ceil((hi[0] - lo[0]) / GRID)) + 1)

    def cells(self, pts: np.ndarray) -> np.ndarray:
        return np.rint((np.asarray(pts) - self.lo) / GRID).astype(np.int32)

    def world(self, cells: np.ndarray) -> np.ndarray:
        return np.asarray(cells, float) * GRID + self.lo

    def mask(self, polys) -> np.ndarray:
        m = np.zeros(self.shape, np.uint8)
        for p in polys:
            cv2.fillPoly(m, [self.cells(p).reshape(-1, 1, 2)], 1)
        return m

    def free(self, m: np.ndarray, poly: np.ndarray) -> bool:
        """Whether a footprint polygon (world) covers no set cell of m (and lies in the grid)."""
        c = self.cells(poly)
        if (c < 0).any() or (c[:, 0] >= self.shape[1]).any() or (c[:, 1] >= self.shape[0]).any():
            return False
        x0, y0 = c.min(axis=0)
        x1, y1 = c.max(axis=0) + 1
        sub = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(sub, (c - [x0, y0]).reshape(-1, 1, 2), 1)
        return not (sub & m[y0:y1, x0:x1]).any()

    def take(self, m: np.ndarray, poly: np.ndarray) -> None:
        cv2.fillConvexPoly(m, self.cells(poly).reshape(-1, 1, 2), 1)

    def outlines(self, m: np.ndarray, eps: float = 0.3) -> list[np.ndarray]:
        cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        out = []
        for c in cs:
            c = cv2.approxPolyDP(c, eps / GRID, True).reshape(-1, 2)
            if len(c) >= 3:
                out.append(self.world(c))
        return out


def _disk(r_m: float) -> np.ndarray:
    k = 2 * int(np.ceil(r_m / GRID)) + 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def _footprint(x, y, yaw, l, w) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    f, r = np.array([c, s]) * l / 2, np.array([-s, c]) * w / 2
    p = np.array([x, y])
    return np.array([p + f - r, p + f + r, p - f + r, p - f - r])


def _place(grid: _Grid, taken, p, size: float, put) -> None:
    """Calls `put()` to build an object at p when its square footprint, `size` [m] across, is
    free ground, and takes that ground."""
    foot = _footprint(*p, 0.0, size, size)
    if grid.free(taken, foot):
        put()
        grid.take(taken, foot)


def _dead_end_extensions(network, reach: float = 150.0) -> list[np.ndarray]:
    """Footprints that carry each lane past a dead end (no lane going on from it)."""
    lanes = [ln for a in network.graph.values() for b in a.values() for ln in b]
    starts = np.array([ln.position(0, 0) for ln in lanes])
    ends = np.array([ln.position(ln.length, 0) for ln in lanes])
    h0 = np.array([ln.heading_at(0) for ln in lanes])
    h1 = np.array([ln.heading_at(ln.length) for ln in lanes])
    out = []
    for k, ln in enumerate(lanes):
        w = ln.width_at(0) + 4.0
        for p, h, others, oh, sign in ((ends[k], h1[k], starts, h0, 1.0), (starts[k], h0[k], ends, h1, -1.0)):
            near = np.linalg.norm(others - p, axis=1) < 1.5
            dh = np.abs((oh - h + np.pi) % (2 * np.pi) - np.pi) < 1.0
            near[k] = False
            if not (near & dh).any():
                d = sign * np.array([np.cos(h), np.sin(h)])
                out.append(_footprint(*(p + d * reach / 2), h, reach, w))
    return out


def _along(outline: np.ndarray, step: float):
    """(points, tangents) every `step` [m] along a closed outline."""
    p = np.vstack([outline, outline[:1]])
    seg = np.diff(p, axis=0)
    ln = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(ln)])
    s = np.arange(0.0, cum[-1], step)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = seg[i] / np.maximum(ln[i], 1e-9)[:, None]
    return p[i] + t * (s - cum[i])[:, None], t


def build(layout, seed: int) -> Scenery:
    """The scenery of a layout for a route seed."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 7])
    paved_polys = [g.points for g in layout.ground if g.layer in (sc.LAYER_ROAD, sc.LAYER_SHOULDER)]
    if not paved_polys:
        return Scenery()
    allp = np.vstack(paved_polys)
    lo, hi = allp.min(axis=0) - 60.0, allp.max(axis=0) + 60.0
    net = layout.network
    speeds = [ln.speed_limit or 0.0 for a in net.graph.values() for b in a.values() for ln in b]
    highway = max(speeds, default=0.0) >= HIGHWAY_SPEED
    grid = _Grid(lo, hi)
    paved = grid.mask(paved_polys)
    ext = paved | grid.mask(_dead_end_extensions(net))
    ground: list[sc.GroundPolygon] = []
    # Grass variation far and near (under everything else).
    for _ in range(int(rng.integers(20, 30))):
        c = rng.uniform(lo, hi)
        n = int(rng.integers(5, 8))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = rng.uniform(3.0, 14.0) * rng.uniform(0.6, 1.0, n)
        poly = c + np.stack([np.cos(ang) * r, np.sin(ang) * r], axis=1)
        ground.append(sc.GroundPolygon(poly, GRASS[int(rng.integers(len(GRASS)))], LAYER_GRASS_PATCH))
    if highway:
        for poly in grid.outlines(cv2.dilate(paved, _disk(1.2))):
            ground.append(sc.GroundPolygon(poly, COLOR_VERGE, LAYER_KERB))
    else:
        for poly in grid.outlines(cv2.dilate(paved, _disk(KERB_W + PAVEMENT_W))):
            ground.append(sc.GroundPolygon(poly, COLOR_PAVEMENT, LAYER_PAVEMENT))
        for poly in grid.outlines(cv2.dilate(paved, _disk(KERB_W))):
            ground.append(sc.GroundPolygon(poly, COLOR_KERB, LAYER_KERB))
    _surface(layout, grid, paved, rng, ground)
    solids = _Solids()
    taken = cv2.dilate(ext, _disk(0.4 if highway else KERB_W + 0.2))
    if highway:
        _highway_objects(grid, ext, taken, rng, solids)
    else:
        _urban_objects(grid, ext, taken, rng, solids)
    return solids.scenery(ground)


def _surface(layout, grid: _Grid, paved: np.ndarray, rng, ground: list) -> None:
    """Patches and wear on the road, worn markings, puddles that show when the road is wet."""
    ys, xs = np.nonzero(cv2.erode(paved, _disk(1.0)))
    if len(xs) == 0:
        return
    pick = rng.integers(0, len(xs), size=int(min(40, 8 + len(xs) // 800)))
    for k in pick:
        c = grid.world(np.array([xs[k], ys[k]]))
        yaw = rng.uniform(0, np.pi)
        poly = _footprint(c[0], c[1], yaw, rng.uniform(0.8, 5.0), rng.uniform(0.6, 2.5))
        ground.append(sc.GroundPolygon(poly, ROAD_PATCH[int(rng.integers(len(ROAD_PATCH)))], sc.LAYER_ROAD))
    for k in rng.integers(0, len(xs), size=int(min(40, 6 + len(xs) // 800))):
        c = grid.world(np.array([xs[k], ys[k]]))
        n = 7
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        r = rng.uniform(0.4, 1.4) * rng.uniform(0.7, 1.0, n)
        poly = c + np.stack([np.cos(ang) * r * 1.5, np.sin(ang) * r], axis=1)
        ground.append(sc.GroundPolygon(poly, PUDDLE, sc.LAYER_ROAD, when="wet"))
    # Marking wear: road-coloured flecks on the lines.
    for a in layout.network.graph.values():
        for lanes in a.values():
            for ln in lanes:
                if not hasattr(ln, "start") or ln.length < 20.0:
                    continue
                w = ln.width_at(0)
                for s0 in rng.uniform(0, ln.length, size=int(ln.length // 25)):
                    lat = w / 2 * (1 if rng.random() < 0.5 else -1)
                    l = rng.uniform(0.3, 1.2)
                    q = np.array([ln.position(s0, lat - 0.1), ln.position(s0 + l, lat - 0.1),
                                  ln.position(s0 + l, lat + 0.1), ln.position(s0, lat + 0.1)])
                    ground.append(sc.GroundPolygon(q, sc.COLOR_ROAD, sc.LAYER_MARKING))


def _normal(grid: _Grid, ext: np.ndarray, p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit normal of the outline at p pointing away from the paved surface."""
    n = np.array([-t[1], t[0]])
    probe = grid.cells(p + n * 2.0)
    inside = (0 <= probe[1] < ext.shape[0] and 0 <= probe[0] < ext.shape[1]) and ext[probe[1], probe[0]]
    return -n if inside else n


def _lamp(solids: _Solids, p, n, height: float = 7.0) -> None:
    solids.begin()
    yaw = float(np.arctan2(-n[1], -n[0]))  # the arm reaches over the road
    solids.box(p[0], p[1], 0.0, 0.16, 0.16, height, yaw, POLE)
    q = p - n * 0.9
    head = solids.box(q[0], q[1], height - 0.15, 1.9, 0.3, 0.16, yaw, (70, 72, 76))
    solids.decal(head, 5, 0.1, 0.9, 0.1, 0.9, (200, 200, 190), ap.LAMP)
    solids.end(1.5)


def _tree(solids: _Solids, rng, p, scale: float = 1.0) -> None:
    solids.begin()
    h_trunk = rng.uniform(1.8, 3.0) * scale
    solids.box(p[0], p[1], 0.0, 0.32 * scale, 0.32 * scale, h_trunk + 0.4, rng.uniform(0, np.pi), TRUNK)
    green = np.array(FOLIAGE[int(rng.integers(len(FOLIAGE)))]) + rng.uniform(-8, 8, 3)
    w = rng.uniform(2.4, 4.2) * scale
    h = rng.uniform(2.2, 4.5) * scale
    yaw = rng.uniform(0, np.pi)
    solids.box(p[0], p[1], h_trunk, w, w, h, yaw, green, top=green * 1.15)
    solids.end(w)


def _sign(solids: _Solids, rng, p, n) -> None:
    solids.begin()
    yaw = float(np.arctan2(-n[1], -n[0]))  # the plate faces the road
    solids.box(p[0], p[1], 0.0, 0.07, 0.07, 2.1, yaw, POLE)
    kind = int(rng.integers(3))
    col = ((30, 70, 160), (236, 236, 236), (30, 110, 60))[kind]
    plate = solids.box(*(p - n * 0.05), 1.9, 0.04, 0.75, 0.65, yaw, (170, 170, 170), sides=col)
    solids.decal(plate, 0, 0.15, 0.85, 0.15, 0.85, ((236, 236, 236), (200, 30, 30), (236, 236, 236))[kind])
    solids.end(1.0)


def _highway_sign(solids: _Solids, p, n) -> None:
    solids.begin()
    yaw = float(np.arctan2(-n[1], -n[0]))
    solids.box(p[0], p[1], 0.0, 0.12, 0.12, 2.5, yaw, POLE)
    plate = solids.box(*(p - n * 0.08), 2.5, 0.06, 3.0, 1.6, yaw, (170, 170, 170), sides=(30, 110, 60))
    solids.decal(plate, 0, 0.08, 0.92, 0.12, 0.18, (236, 236, 236))
    solids.decal(plate, 0, 0.2, 0.8, 0.45, 0.65, (236, 236, 236))
    solids.end(1.6)


def _building(solids: _Solids, rng, c, yaw, l, w, h) -> None:
    solids.begin()
    col = np.array(FACADE[int(rng.integers(len(FACADE)))]) + rng.uniform(-10, 10, 3)
    roof = (90, 88, 86) if rng.random() < 0.7 else (120, 70, 60)
    row = solids.box(c[0], c[1], 0.0, l, w, h, yaw, col, top=roof)
    glass = np.array((60, 72, 86) if rng.random() < 0.6 else (88, 104, 120), float)
    # A shop front, and the upper floors' windows as one band.
    for f in (0, 1, 2, 3):
        solids.decal(row, f, 0.06, 0.94, 0.3 / h, 2.6 / h, glass, ap.WINDOW_LIT if rng.random() < 0.6 else ap.PLAIN)
        if h > 7.0:
            role = ap.WINDOW_LIT if rng.random() < 0.25 else ap.PLAIN
            solids.decal(row, f, 0.1, 0.9, 4.0 / h, 1.0 - 1.5 / h, glass * 1.15, role)
    solids.end(0.5 * float(np.hypot(l, w)))


def _urban_objects(grid: _Grid, ext, taken, rng, solids: _Solids) -> None:
    kerb_line = grid.outlines(cv2.dilate(ext, _disk(KERB_W + 0.6)))
    for outline in kerb_line:
        pts, tan = _along(outline, 1.0)
        next_lamp, next_tree, next_sign = rng.uniform(5, 30), rng.uniform(2, 12), rng.uniform(20, 60)
        for k in range(len(pts)):
            n = _normal(grid, ext, pts[k], tan[k])
            if k >= next_lamp:
                _place(grid, taken, pts[k], 0.4, lambda: _lamp(solids, pts[k], n))
                next_lamp = k + rng.uniform(34, 46)
            if k >= next_tree:
                p = pts[k] + n * rng.uniform(1.2, 2.2)
                _place(grid, taken, p, 1.0, lambda: _tree(solids, rng, p, rng.uniform(0.8, 1.1)))
                next_tree = k + rng.uniform(16, 30)
            if k >= next_sign:
                p = pts[k] + n * 0.3
                _place(grid, taken, p, 0.3, lambda: _sign(solids, rng, p, n))
                next_sign = k + rng.uniform(50, 110)
    # Buildings beyond the pavement, in a row along the street with gaps.
    for outline in grid.outlines(cv2.dilate(ext, _disk(KERB_W + PAVEMENT_W + 0.8))):
        pts, tan = _along(outline, 1.0)
        k = int(rng.integers(0, 6))
        while k < len(pts):
            l = rng.uniform(12.0, 30.0)
            w = rng.uniform(8.0, 16.0)
            h = float(rng.choice([rng.uniform(5, 10), rng.uniform(9, 16), rng.uniform(14, 30)], p=[0.4, 0.4, 0.2]))
            j = min(k + int(l / 2), len(pts) - 1)
            t = tan[j]
            n = _normal(grid, ext, pts[j], t)
            setback = rng.uniform(0.3, 3.0)
            c = pts[j] + n * (setback + w / 2)
            yaw = float(np.arctan2(t[1], t[0]))
            foot = _footprint(*c, yaw, l, w)
            if grid.free(taken, foot):
                _building(solids, rng, c, yaw, l, w, h)
                grid.take(taken, _footprint(*c, yaw, l + 1.0, w + 1.0))
                k += int(l + (rng.uniform(0.0, 6.0) if rng.random() < 0.4 else 0.0))
            else:
                k += 3


def _highway_objects(grid: _Grid, ext, taken, rng, solids: _Solids) -> None:
    for outline in grid.outlines(cv2.dilate(ext, _disk(1.0)), eps=0.25):
        # Guard rail along the edge, in straight pieces of at most 20 m.
        p = np.vstack([outline, outline[:1]])
        for a, b in zip(p[:-1], p[1:]):
            d = b - a
            ln = float(np.hypot(*d))
            if ln < 0.5:
                continue
            n_seg = int(np.ceil(ln / 20.0))
            yaw = float(np.arctan2(d[1], d[0]))
            for i in range(n_seg):
                c = a + d * (i + 0.5) / n_seg
                solids.begin()
                solids.box(c[0], c[1], 0.45, ln / n_seg, 0.1, 0.32, yaw, METAL)
                solids.end(ln / n_seg / 2)
        pts, tan = _along(outline, 1.0)
        next_tree, next_pole, next_sign = rng.uniform(0, 10), rng.uniform(10, 50), rng.uniform(40, 120)
        for k in range(len(pts)):
            n = _normal(grid, ext, pts[k], tan[k])
            if k >= next_tree:
                p = pts[k] + n * rng.uniform(5.0, 30.0)
                _place(grid, taken, p, 2.0, lambda: _tree(solids, rng, p, rng.uniform(0.9, 1.4)))
                next_tree = k + rng.uniform(6, 22)
            if k >= next_pole:
                p = pts[k] + n * 1.8
                _place(grid, taken, p, 0.4, lambda: _lamp(solids, p, n, height=10.0))
                next_pole = k + rng.uniform(40, 60)
            if k >= next_sign:
                p = pts[k] + n * 2.5
                _place(grid, taken, p, 0.5, lambda: _highway_sign(solids, p, n))
                next_sign = k + rng.uniform(120, 220)
