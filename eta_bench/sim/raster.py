"""A compiled scanline rasteriser: every polygon and disc of a frame filled in one call.

The camera used to hand each face, decal and lamp to OpenCV on its own (100-200 calls a frame,
each with its Python and argument-conversion cost); here a frame's fills are one list, drawn in
list order by one Numba function, so that the per-fill cost is a few hundred nanoseconds.

Coordinates are OpenCV's fixed point with SHIFT fractional bits, integer values at pixel centres
(what camera._fixed and Camera._pixels produce). Coverage follows OpenCV's LINE_8 fills: a pixel
row is filled from the rounded left crossing to the rounded right one, and a shape thinner than a
row is still drawn on the row nearest to it, so that thin poles, lines and far lamps keep at
least one pixel. Polygons are filled by the even-odd rule (convex or not); a disc is an item of
0 vertices whose centre is pts[start] and whose radius is pts[start + 1, 0].
"""
from __future__ import annotations

import numpy as np
from numba import njit

SHIFT = 4
ONE = float(1 << SHIFT)


@njit(cache=True, nogil=True)
def _span(img, r, x0, x1, c0, c1, c2):
    w = img.shape[1]
    a = int(np.floor(x0 / ONE + 0.5))
    b = int(np.floor(x1 / ONE + 0.5))
    if a < 0:
        a = 0
    if b > w - 1:
        b = w - 1
    for c in range(a, b + 1):
        img[r, c, 0] = c0
        img[r, c, 1] = c1
        img[r, c, 2] = c2


@njit(cache=True, nogil=True)
def _disc(img, cx, cy, rad, c0, c1, c2):
    h = img.shape[0]
    r0 = max(int(np.floor((cy - rad) / ONE + 0.5)), 0)
    r1 = min(int(np.floor((cy + rad) / ONE + 0.5)), h - 1)
    for r in range(r0, r1 + 1):
        dy = min(max(r * ONE, cy - rad), cy + rad) - cy
        hw = np.sqrt(max(rad * rad - dy * dy, 0.0))
        _span(img, r, cx - hw, cx + hw, c0, c1, c2)


@njit(cache=True, nogil=True)
def _poly(img, px, py, n, c0, c1, c2, xs):
    """Even-odd fill of the polygon (px[:n], py[:n]); xs: scratch of at least n entries."""
    h = img.shape[0]
    ymin, ymax = 1e30, -1e30
    for k in range(n):
        ymin = min(ymin, py[k])
        ymax = max(ymax, py[k])
    r0 = max(int(np.floor(ymin / ONE + 0.5)), 0)
    r1 = min(int(np.floor(ymax / ONE + 0.5)), h - 1)
    flat = ymax - ymin < 2e-3
    for r in range(r0, r1 + 1):
        if flat:  # a horizontal sliver: its extent on its row
            lo, hi = 1e30, -1e30
            for k in range(n):
                lo = min(lo, px[k])
                hi = max(hi, px[k])
            _span(img, r, lo, hi, c0, c1, c2)
            continue
        # The row's line, moved into the polygon where the row is just past its top or bottom.
        yc = min(max(r * ONE, ymin), ymax - 1e-3)
        m = 0
        for k in range(n):
            j = k + 1 if k + 1 < n else 0
            ay, by = py[k], py[j]
            if (ay <= yc < by) or (by <= yc < ay):
                xs[m] = px[k] + (yc - ay) * (px[j] - px[k]) / (by - ay)
                m += 1
        for a in range(1, m):  # insertion sort of the few crossings, then even-odd spans
            v = xs[a]
            b = a - 1
            while b >= 0 and xs[b] > v:
                xs[b + 1] = xs[b]
                b -= 1
            xs[b + 1] = v
        for a in range(0, m - 1, 2):
            _span(img, r, xs[a], xs[a + 1], c0, c1, c2)


@njit(cache=True, nogil=True)
def fill(img, pts, starts, counts, colors, order):
    """Fill items order[0], order[1], ... of (pts, starts, counts) in colors (uint8 RGB) into img
    (H, W, 3) uint8, later items over earlier ones."""
    most = 2
    for q in range(order.shape[0]):
        most = max(most, counts[order[q]])
    xs = np.empty(most + 1, np.float64)
    px = np.empty(most + 1, np.float64)
    py = np.empty(most + 1, np.float64)
    for q in range(order.shape[0]):
        i = order[q]
        s = starts[i]
        n = counts[i]
        c0, c1, c2 = colors[i, 0], colors[i, 1], colors[i, 2]
        if n == 0:
            _disc(img, float(pts[s, 0]), float(pts[s, 1]), float(pts[s + 1, 0]), c0, c1, c2)
        elif n >= 3:
            for k in range(n):
                px[k] = pts[s + k, 0]
                py[k] = pts[s + k, 1]
            _poly(img, px, py, n, c0, c1, c2, xs)


def warm() -> None:
    """Compile (or load the cached compilation of) the rasteriser."""
    img = np.zeros((4, 4, 3), np.uint8)
    pts = np.array([[0, 0], [32, 0], [32, 32], [16, 16], [16, 0]], np.int32)
    fill(img, pts, np.array([0, 3], np.int64), np.array([3, 0], np.int64), np.full((2, 3), 9, np.uint8),
         np.array([0, 1], np.int64))


NEAR = 0.5  # [m] = camera.NEAR_PLANE
LIM = 1.0e6 * ONE  # fixed-point coordinate guard, as camera._COORD_LIMIT
# Decal roles (appearance.PLAIN ...) and the rows of the emissive colour table (appearance.EMISSIVE_RGB).
_TAIL, _HEAD, _IND_L, _IND_R, _BAR_A, _BAR_B, _WIN, _LAMP = 1, 2, 3, 4, 5, 6, 7, 8
_E_BRAKE, _E_TAIL, _E_HEAD, _E_IND, _E_BAR_A, _E_BAR_B, _E_WIN, _E_LAMP = range(8)
_FACES = np.array([[0, 1, 5, 4], [2, 3, 7, 6], [3, 0, 4, 7], [1, 2, 6, 5], [4, 5, 6, 7], [0, 3, 2, 1]])


@njit(cache=True, nogil=True)
def _to_px(x, y, z, cam):
    k = cam[0] / max(z, NEAR)
    return np.rint(min(max(x * k + cam[1], -LIM), LIM)), np.rint(min(max(y * k + cam[2], -LIM), LIM))


@njit(cache=True, nogil=True)
def draw_solids(img, order, pts, vis, shaded, dec_k, dec_face, dec_uv, dec_alb, dec_role, dec_owner,
                light, fog, brake, ind, state, em_rgb, fog_rgb, ex_start, ex_off, ex_pts, ex_counts, ex_colors, cam, lod):
    """Draw kept rows in `order` (painter's), each as its faces, its decals, then its extra items.

    pts (K, 9, 3): the rows' corners in the camera frame; vis (K, 6): faces towards the eye;
    shaded (K, 6, 3): face colours; decals: kept row, face, (u0, u1, v0, v1), albedo, role, owner
    actor (-1: none); light (K, 6, 3), fog (K,): of the rows; brake, ind: per actor; state: night,
    indicator blink on, light bar A on, gain; extras: row k's fill items (as in fill) are ex_start[k]..ex_start[k+1], their points from ex_off[k];
    cam: f * 2^SHIFT, cu, cv (fixed-point principal point); lod: face area [px2], decal span [px],
    glow radius [px]."""
    nk = pts.shape[0]
    nd = dec_k.shape[0]
    # Decals grouped by row, stable.
    cnt = np.zeros(nk + 1, np.int64)
    for d in range(nd):
        if dec_k[d] >= 0:
            cnt[dec_k[d] + 1] += 1
    for k in range(nk):
        cnt[k + 1] += cnt[k]
    by_row = np.empty(nd, np.int64)
    fillp = cnt[:nk].copy()
    for d in range(nd):
        if dec_k[d] >= 0:
            by_row[fillp[dec_k[d]]] = d
            fillp[dec_k[d]] += 1
    night, blink, flash_a, gain = state[0] > 0, state[1] > 0, state[2] > 0, state[3]
    px = np.empty(16, np.float64)
    py = np.empty(16, np.float64)
    xs = np.empty(16, np.float64)
    qx = np.empty(8, np.float64)
    qy = np.empty(8, np.float64)
    face_lod = 2.0 * lod[0] * ONE * ONE
    for q in range(order.shape[0]):
        k = order[q]
        front = True
        for c in range(8):
            if pts[k, c, 2] < NEAR:
                front = False
        if front:
            for c in range(8):
                qx[c], qy[c] = _to_px(pts[k, c, 0], pts[k, c, 1], pts[k, c, 2], cam)
        for f in range(6):
            if not vis[k, f]:
                continue
            col = shaded[k, f]
            if front:
                a, b, c, d = _FACES[f, 0], _FACES[f, 1], _FACES[f, 2], _FACES[f, 3]
                area2 = abs((qx[c] - qx[a]) * (qy[d] - qy[b]) - (qy[c] - qy[a]) * (qx[d] - qx[b]))
                if area2 < face_lod:
                    continue
                for j in range(4):
                    px[j] = qx[_FACES[f, j]]
                    py[j] = qy[_FACES[f, j]]
                _poly(img, px, py, 4, col[0], col[1], col[2], xs)
            else:  # clip the face to z >= NEAR (Sutherland-Hodgman), then project
                n = 0
                for j in range(4):
                    a = _FACES[f, j]
                    b = _FACES[f, (j + 1) % 4]
                    za, zb = pts[k, a, 2], pts[k, b, 2]
                    if za >= NEAR:
                        px[n], py[n] = _to_px(pts[k, a, 0], pts[k, a, 1], za, cam)
                        n += 1
                    if (za >= NEAR) != (zb >= NEAR):
                        t = (NEAR - za) / (zb - za)
                        px[n], py[n] = _to_px(pts[k, a, 0] + t * (pts[k, b, 0] - pts[k, a, 0]),
                                              pts[k, a, 1] + t * (pts[k, b, 1] - pts[k, a, 1]), za + t * (zb - za), cam)
                        n += 1
                if n >= 3:
                    _poly(img, px, py, n, col[0], col[1], col[2], xs)
        for e in range(cnt[k], cnt[k + 1]):
            d = by_row[e]
            f = dec_face[d]
            if not vis[k, f]:
                continue
            a0, a1, a3 = _FACES[f, 0], _FACES[f, 1], _FACES[f, 3]
            ok = True
            for j in range(4):
                u = dec_uv[d, 0] if (j == 0 or j == 3) else dec_uv[d, 1]
                v = dec_uv[d, 2] if j < 2 else dec_uv[d, 3]
                x = pts[k, a0, 0] + u * (pts[k, a1, 0] - pts[k, a0, 0]) + v * (pts[k, a3, 0] - pts[k, a0, 0])
                y = pts[k, a0, 1] + u * (pts[k, a1, 1] - pts[k, a0, 1]) + v * (pts[k, a3, 1] - pts[k, a0, 1])
                z = pts[k, a0, 2] + u * (pts[k, a1, 2] - pts[k, a0, 2]) + v * (pts[k, a3, 2] - pts[k, a0, 2])
                if z < NEAR:
                    ok = False
                px[j], py[j] = _to_px(x, y, z, cam)
            if not ok:
                continue
            span = max(max(px[0], px[1], px[2], px[3]) - min(px[0], px[1], px[2], px[3]),
                       max(py[0], py[1], py[2], py[3]) - min(py[0], py[1], py[2], py[3]))
            role = dec_role[d]
            o = dec_owner[d]
            br = o >= 0 and brake[o]
            iv = ind[o] if o >= 0 else 0
            code = -1
            if role == _TAIL and (br or night):
                code = _E_BRAKE if br else _E_TAIL
            elif night and role == _HEAD:
                code = _E_HEAD
            elif night and role == _WIN:
                code = _E_WIN
            elif night and role == _LAMP:
                code = _E_LAMP
            elif blink and ((role == _IND_L and iv < 0) or (role == _IND_R and iv > 0)):
                code = _E_IND
            elif flash_a and role == _BAR_A:
                code = _E_BAR_A
            elif (not flash_a) and role == _BAR_B:
                code = _E_BAR_B
            if code < 0 and span < lod[1] * ONE:
                continue
            fg = fog[k]
            if code >= 0:
                fe = 0.3 * fg
                r_ = np.rint(em_rgb[code, 0] * (1 - fe) + fog_rgb[0] * fe)
                g_ = np.rint(em_rgb[code, 1] * (1 - fe) + fog_rgb[1] * fe)
                b_ = np.rint(em_rgb[code, 2] * (1 - fe) + fog_rgb[2] * fe)
            else:
                r_ = np.rint(dec_alb[d, 0] * light[k, f, 0] * gain * (1 - fg) + fog_rgb[0] * gain * fg)
                g_ = np.rint(dec_alb[d, 1] * light[k, f, 1] * gain * (1 - fg) + fog_rgb[1] * gain * fg)
                b_ = np.rint(dec_alb[d, 2] * light[k, f, 2] * gain * (1 - fg) + fog_rgb[2] * gain * fg)
            c0 = np.uint8(min(max(r_, 0.0), 255.0))
            c1 = np.uint8(min(max(g_, 0.0), 255.0))
            c2 = np.uint8(min(max(b_, 0.0), 255.0))
            _poly(img, px, py, 4, c0, c1, c2, xs)
            if code >= 0 and code != _E_WIN:
                rad = max(lod[2] * (1.4 if night else 1.0), 0.3 * span / ONE)
                gx = np.floor((px[0] + px[1] + px[2] + px[3]) * 0.25)
                gy = np.floor((py[0] + py[1] + py[2] + py[3]) * 0.25)
                _disc(img, gx, gy, np.rint(rad * ONE), c0, c1, c2)
        s = ex_off[k]
        for e in range(ex_start[k], ex_start[k + 1]):
            n = ex_counts[e]
            if e > ex_start[k]:
                s += 2 if ex_counts[e - 1] == 0 else ex_counts[e - 1]
            col = ex_colors[e]
            if n == 0:
                _disc(img, float(ex_pts[s, 0]), float(ex_pts[s, 1]), float(ex_pts[s + 1, 0]), col[0], col[1], col[2])
            elif 3 <= n <= 16:
                for j in range(n):
                    px[j] = ex_pts[s + j, 0]
                    py[j] = ex_pts[s + j, 1]
                _poly(img, px, py, n, col[0], col[1], col[2], xs)


@njit(cache=True, nogil=True)
def draw_ground(img, verts, starts, lens, centre, bb_min, bb_max, reach, colors, order, pos, rot, planes,
                max_range2, cam):
    """Fill ground polygons (z = 0, world x-y vertices packed in verts) in `order`, each culled by
    its bounding circle (centre, reach as in camera._GroundCache) against the view frustum and by
    its bounding box's distance against max_range2, clipped to z_cam >= NEAR, then projected."""
    most = 3
    for q in range(order.shape[0]):
        most = max(most, lens[order[q]])
    cx = np.empty(most, np.float64)
    cy = np.empty(most, np.float64)
    cz = np.empty(most, np.float64)
    px = np.empty(2 * most + 2, np.float64)
    py = np.empty(2 * most + 2, np.float64)
    xs = np.empty(2 * most + 2, np.float64)
    ox = -(rot[0, 0] * pos[0] + rot[0, 1] * pos[1]) - pos[2] * rot[0, 2]
    oy = -(rot[1, 0] * pos[0] + rot[1, 1] * pos[1]) - pos[2] * rot[1, 2]
    oz = -(rot[2, 0] * pos[0] + rot[2, 1] * pos[1]) - pos[2] * rot[2, 2]
    for q in range(order.shape[0]):
        i = order[q]
        x, y = centre[i, 0], centre[i, 1]
        a = rot[0, 0] * x + rot[0, 1] * y + ox
        b = rot[1, 0] * x + rot[1, 1] * y + oy
        c = rot[2, 0] * x + rot[2, 1] * y + oz
        out = False
        for p in range(5):
            if planes[p, 0] * a + planes[p, 1] * b + planes[p, 2] * c > reach[i, p]:
                out = True
        dx = max(bb_min[i, 0] - pos[0], pos[0] - bb_max[i, 0], 0.0)
        dy = max(bb_min[i, 1] - pos[1], pos[1] - bb_max[i, 1], 0.0)
        if out or dx * dx + dy * dy > max_range2:
            continue
        s, n = starts[i], lens[i]
        behind = False
        for k in range(n):
            x, y = verts[s + k, 0], verts[s + k, 1]
            cx[k] = rot[0, 0] * x + rot[0, 1] * y + ox
            cy[k] = rot[1, 0] * x + rot[1, 1] * y + oy
            cz[k] = rot[2, 0] * x + rot[2, 1] * y + oz
            if cz[k] < NEAR:
                behind = True
        m = 0
        for k in range(n):
            if not behind:
                px[m], py[m] = _to_px(cx[k], cy[k], cz[k], cam)
                m += 1
                continue
            j = k + 1 if k + 1 < n else 0
            za, zb = cz[k], cz[j]
            if za >= NEAR:
                px[m], py[m] = _to_px(cx[k], cy[k], za, cam)
                m += 1
            if (za >= NEAR) != (zb >= NEAR):
                t = (NEAR - za) / (zb - za)
                px[m], py[m] = _to_px(cx[k] + t * (cx[j] - cx[k]), cy[k] + t * (cy[j] - cy[k]), za + t * (zb - za), cam)
                m += 1
        if m >= 3:
            _poly(img, px, py, m, colors[i, 0], colors[i, 1], colors[i, 2], xs)


@njit(cache=True, nogil=True)
def prepare_solids(rows, albedo, ent, eye, rot, planes, prm, sun_dir, tint, fog_rgb):
    """Upright boxes (rows: 1, x, y, z0, L, W, H, yaw; albedo (N, 6, 3); ent: object of each row)
    seen from the eye: which are drawn, their corners and lamp point in the camera frame, faces
    towards the eye, shading and fog, and the painter's order.

    prm: max range + slack [m], focal length [px], LOD [px], ambient, sun, fog_max, visibility
    [m], gain, lamp offset [m]. Returns (at, pts (K, 9, 3), vis (K, 6), shaded (K, 6, 3) uint8,
    light (K, 6, 3), fog (K,), dist (K,), dot (K,): light forward . (lamp - eye), order (K,)):
    at[r] is row r's place among the K kept rows (-1: not drawn); order lists them far to near by
    their object's first row's distance, rows of an object in order."""
    nr = rows.shape[0]
    at = np.full(nr, -1, np.int64)
    ex, ey, ez = eye[0], eye[1], eye[2]
    lim2 = prm[0] * prm[0]
    f, lod_px = prm[1], prm[2]
    ambient, sun, fog_max, visib, gain, off = prm[3], prm[4], prm[5], prm[6], prm[7], prm[8]
    cam = np.empty((nr, 9, 3))
    vis_all = np.zeros((nr, 6), np.bool_)
    d2_all = np.empty(nr)
    dot_all = np.empty(nr)
    dx8 = (0.5, 0.5, -0.5, -0.5, 0.5, 0.5, -0.5, -0.5)
    dy8 = (0.5, -0.5, -0.5, 0.5, 0.5, -0.5, -0.5, 0.5)
    k = 0
    for r in range(nr):
        x, y, z0, L, W, H, yaw = rows[r, 1], rows[r, 2], rows[r, 3], rows[r, 4], rows[r, 5], rows[r, 6], rows[r, 7]
        c, s = np.cos(yaw), np.sin(yaw)
        rx, ry, rz = x - ex, y - ey, z0 + 0.5 * H - ez
        d2 = rx * rx + ry * ry + rz * rz
        d2_all[r] = d2
        if d2 > lim2:
            continue
        lx = -rx * c - ry * s  # the eye in the box frame: along, right, above the bottom
        ly = rx * s - ry * c
        hz = ez - z0
        v = (lx - 0.5 * L > 0, -lx - 0.5 * L > 0, ly - 0.5 * W > 0, -ly - 0.5 * W > 0, hz - H > 0, -hz > 0)
        if not (v[0] or v[1] or v[2] or v[3] or v[4] or v[5]):
            continue
        zmax, zsum = -1e30, 0.0
        for j in range(9):
            if j < 8:
                wx = x + dx8[j] * L * c - dy8[j] * W * s
                wy = y + dx8[j] * L * s + dy8[j] * W * c
                wz = z0 + (H if j >= 4 else 0.0)
            else:  # a light's lamp, in front of its housing
                wx, wy, wz = x + off * c, y + off * s, z0 + 0.5 * H
            px, py, pz = wx - ex, wy - ey, wz - ez
            for i in range(3):
                cam[r, j, i] = rot[i, 0] * px + rot[i, 1] * py + rot[i, 2] * pz
            if j < 8:
                zmax = max(zmax, cam[r, j, 2])
                zsum += cam[r, j, 2]
        if zmax < NEAR:
            continue
        inside = True
        for p in range(4):
            lo = 1e30
            for j in range(8):
                lo = min(lo, planes[p, 0] * cam[r, j, 0] + planes[p, 1] * cam[r, j, 1] + planes[p, 2] * cam[r, j, 2])
            if lo > 0.0:
                inside = False
        if not inside:
            continue
        if f * np.sqrt(L * L + W * W + H * H) < lod_px * max(zsum * 0.125, NEAR):
            continue
        for i in range(6):
            vis_all[r, i] = v[i]
        dot_all[r] = c * rx + s * ry + off
        at[r] = k
        k += 1
    pts = np.empty((k, 9, 3))
    vis = np.empty((k, 6), np.bool_)
    shaded = np.empty((k, 6, 3), np.uint8)
    light = np.empty((k, 6, 3))
    fog = np.empty(k)
    dist = np.empty(k)
    dot = np.empty(k)
    n_ent = 0
    for r in range(nr):
        n_ent = max(n_ent, ent[r] + 1)
    first = np.full(n_ent, -1, np.int64)
    for r in range(nr):
        if first[ent[r]] < 0:
            first[ent[r]] = r
    key = np.empty(k)
    sx, sy, sz = sun_dir[0], sun_dir[1], sun_dir[2]
    for r in range(nr):
        q = at[r]
        if q < 0:
            continue
        pts[q] = cam[r]
        vis[q] = vis_all[r]
        c, s = np.cos(rows[r, 7]), np.sin(rows[r, 7])
        lam = (sx * c + sy * s, -sx * c - sy * s, sy * c - sx * s, -sy * c + sx * s, sz, -sz)
        d = np.sqrt(d2_all[r])
        fg = fog_max * (1.0 - np.exp(-d / visib))
        fog[q], dist[q], dot[q] = fg, d, dot_all[r]
        key[q] = -d2_all[first[ent[r]]]
        for i in range(6):
            li = ambient + sun * max(lam[i], 0.0)
            for ch in range(3):
                lt = li * tint[ch]
                light[q, i, ch] = lt
                col = np.rint(albedo[r, i, ch] * (lt * (gain * (1.0 - fg))) + (fog_rgb[ch] * gain) * fg)
                shaded[q, i, ch] = np.uint8(min(max(col, 0.0), 255.0))
    order = np.argsort(key, kind="mergesort")  # stable: rows of an object, and ties, in row order
    return at, pts, vis, shaded, light, fog, dist, dot, order
