r"""Kernels of :mod:`raycast.coverage`: the exact coverage of a SPAD's image by projected faces.

A face (a scene triangle) seen from the pupil's centre ``c`` projects onto the
tangent plane of the receiver's axis ``b`` (coordinates ``t`` along ``e1``,
``e2``: a point :math:`P` goes to :math:`t = ((P-c)\cdot e_1, (P-c)\cdot e_2)
/ (P-c)\cdot b`), a central projection, so its edges stay straight and it is
a convex polygon (the part in front of the near plane
:math:`(P-c)\cdot b \ge z_\text{near}`, clipped first). A SPAD's image is a
parallelogram in ``t`` (the lens maps the sensor linearly onto it:
``raycast.estimator``'s image Jacobian). :func:`visible_areas` cuts it into
convex pieces, each given to the face nearest to ``c`` over it (the
hidden-surface problem solved by polygon clipping, as in Weiler and Atherton,
"Hidden surface removal using polygon area sorting", SIGGRAPH 1977): the
visible area of every candidate face in the SPAD, exactly, up to rounding.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_INV_PI = 1.0 / math.pi
_MAXV = 40  # vertices of one polygon piece
_MAXP = 256  # pieces on the stack
_MAXC = 96  # candidate faces of one SPAD
_MAXU = 4  # uncovered pieces reported per SPAD (gap rays)
_MAXSTEPS = 2048  # pieces taken off the stack for one SPAD

# status of a SPAD (coverage_column)
UNIFORM = 0  # every ray around the SPAD sees one factor
EXACT = 1  # the candidates cover the SPAD
SKY = 2  # the rest is sky (a ray around it escaped)
GAPS = 3  # uncovered pieces left: trace rays into them
FAILED = 4  # too many candidates or pieces: a quadrature instead


@njit(cache=True, nogil=True, error_model="numpy")
def _clip(px, py, n, ax, ay, bx, by, keep_left, ox, oy):  # pragma: no cover - numba
    """Polygon ``px, py[:n]`` clipped by the line a -> b (Sutherland and Hodgman 1974).

    Keeps the side left of a -> b (cross >= 0) if ``keep_left``, else the right.
    Writes ``ox, oy`` and returns their count (-1 beyond the buffer's size).
    """
    m = 0
    ex, ey = bx - ax, by - ay
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        si = ex * (py[i] - ay) - ey * (px[i] - ax)
        sj = ex * (py[j] - ay) - ey * (px[j] - ax)
        if not keep_left:
            si, sj = -si, -sj
        if si >= 0.0:
            if m >= ox.shape[0]:
                return -1
            ox[m], oy[m] = px[i], py[i]
            m += 1
        if (si >= 0.0) != (sj >= 0.0):
            if m >= ox.shape[0]:
                return -1
            w = si / (si - sj)
            ox[m] = px[i] + w * (px[j] - px[i])
            oy[m] = py[i] + w * (py[j] - py[i])
            m += 1
    return m


@njit(cache=True, nogil=True, error_model="numpy")
def _area(px, py, n):  # pragma: no cover - numba
    """Area and centroid of the polygon ``px, py[:n]`` (shoelace; counter-clockwise > 0)."""
    a = 0.0
    cx = 0.0
    cy = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        cr = px[i] * py[j] - px[j] * py[i]
        a += cr
        cx += (px[i] + px[j]) * cr
        cy += (py[i] + py[j]) * cr
    if a == 0.0:
        return 0.0, px[0] if n > 0 else 0.0, py[0] if n > 0 else 0.0
    return 0.5 * a, cx / (3.0 * a), cy / (3.0 * a)


@njit(cache=True, nogil=True, error_model="numpy")
def _inside(px, py, n, qx, qy, nq, tx, ty, ux, uy):  # pragma: no cover - numba
    """Polygon ``p`` clipped to the convex counter-clockwise polygon ``q``: its count in
    ``ux, uy`` (``tx, ty`` scratch; -1 beyond the buffers)."""
    m = n
    for i in range(n):
        ux[i], uy[i] = px[i], py[i]
    for e in range(nq):
        f = e + 1 if e + 1 < nq else 0
        m = _clip(ux, uy, m, qx[e], qy[e], qx[f], qy[f], True, tx, ty)
        if m <= 0:
            return m
        for i in range(m):
            ux[i], uy[i] = tx[i], ty[i]
    return m


@njit(cache=True, nogil=True, error_model="numpy")
def project_face(tri, c, b, e1, e2, z_near, clip_n, clip_d, qx, qy, ps):  # pragma: no cover - numba
    """Face ``tri`` (3, 3) seen from ``c``: its part in front of the near plane and on the
    side ``clip_n . P >= clip_d`` of another plane (a mirror's; ``clip_n = 0`` with
    ``clip_d < 0`` for none), projected to ``t``, counter-clockwise in ``qx, qy`` (``ps``
    (8, >= 6) scratch). Returns the vertex count (0: nothing left)."""
    vx, vy, vz, wx, wy, wz, px, py = ps[0], ps[1], ps[2], ps[3], ps[4], ps[5], ps[6], ps[7]
    n = 3
    for i in range(3):
        vx[i], vy[i], vz[i] = tri[i, 0], tri[i, 1], tri[i, 2]
    for plane in range(2):
        if plane == 0:
            n0, n1, n2, d = clip_n[0], clip_n[1], clip_n[2], clip_d
        else:
            n0, n1, n2 = b[0], b[1], b[2]
            d = z_near + b[0] * c[0] + b[1] * c[1] + b[2] * c[2]
        m = 0
        for i in range(n):
            j = i + 1 if i + 1 < n else 0
            si = n0 * vx[i] + n1 * vy[i] + n2 * vz[i] - d
            sj = n0 * vx[j] + n1 * vy[j] + n2 * vz[j] - d
            if si >= 0.0:
                wx[m], wy[m], wz[m] = vx[i], vy[i], vz[i]
                m += 1
            if (si >= 0.0) != (sj >= 0.0):
                w = si / (si - sj)
                wx[m] = vx[i] + w * (vx[j] - vx[i])
                wy[m] = vy[i] + w * (vy[j] - vy[i])
                wz[m] = vz[i] + w * (vz[j] - vz[i])
                m += 1
        n = m
        for i in range(n):
            vx[i], vy[i], vz[i] = wx[i], wy[i], wz[i]
        if n < 3:
            return 0
    for i in range(n):
        x0, x1, x2 = vx[i] - c[0], vy[i] - c[1], vz[i] - c[2]
        z = x0 * b[0] + x1 * b[1] + x2 * b[2]
        px[i] = (x0 * e1[0] + x1 * e1[1] + x2 * e1[2]) / z
        py[i] = (x0 * e2[0] + x1 * e2[1] + x2 * e2[2]) / z
    a, _, _ = _area(px, py, n)
    if a == 0.0:
        return 0
    for i in range(n):
        k = i if a > 0.0 else n - 1 - i
        qx[i], qy[i] = px[k], py[k]
    return n


@njit(cache=True, nogil=True, error_model="numpy")
def work_buffers():  # pragma: no cover - numba
    """Scratch for :func:`visible_areas` (stack x, y, counts, 10 polygons) and for
    :func:`project_face` (8 x 8), allocated once per column."""
    work = (
        np.empty((_MAXP, _MAXV)),
        np.empty((_MAXP, _MAXV)),
        np.empty(_MAXP, np.int64),
        np.empty((10, _MAXV)),
    )
    return work, np.empty((8, 8))


@njit(cache=True, nogil=True, error_model="numpy")
def inverse_depth(normal, p0, c, b, e1, e2, w):  # pragma: no cover - numba
    r"""The plane (``normal``, ``p0``) as :math:`1/s = w_0 + w_1 t_1 + w_2 t_2`, s the
    parameter of the ray :math:`c + s (b + t_1 e_1 + t_2 e_2)` at which it meets the plane
    (:math:`s = n \cdot (p_0 - c) / n \cdot (b + t_1 e_1 + t_2 e_2)`). Writes ``w`` (3,)."""
    den = (p0[0] - c[0]) * normal[0] + (p0[1] - c[1]) * normal[1] + (p0[2] - c[2]) * normal[2]
    if den == 0.0:
        w[0] = w[1] = w[2] = 0.0
        return
    w[0] = (b[0] * normal[0] + b[1] * normal[1] + b[2] * normal[2]) / den
    w[1] = (e1[0] * normal[0] + e1[1] * normal[1] + e1[2] * normal[2]) / den
    w[2] = (e2[0] * normal[0] + e2[1] * normal[1] + e2[2] * normal[2]) / den


@njit(cache=True, nogil=True, error_model="numpy")
def visible_areas(
    sx, sy, qx, qy, nq, w, prio, is_mirror, area_out, unc, mirror_pieces, work
):  # pragma: no cover - numba
    r"""The visible area of each candidate face inside the convex region ``sx, sy`` (t).

    ``qx, qy`` (m, _MAXV) and ``nq`` (m,) are the candidates' projected polygons
    (counter-clockwise, :func:`project_face`), ``w`` (m, 3) their planes' inverse
    distances along the rays, :math:`1/s = w_0 + w_1 t_1 + w_2 t_2` (affine in t:
    :func:`inverse_depth`). Of two coplanar faces that overlap (z-fighting: the
    street's wheel caps on its car bodies' sides) the one of larger ``prio`` is
    seen (the later face, as Embree gives the street).
    A stack of convex pieces starts with the region; a piece that no candidate
    overlaps is uncovered; otherwise a candidate that overlaps it is replaced by
    any other that is nearer to ``c`` over all their common part (the inverse
    depths of two planes differ by an affine function of t: where its sign changes
    inside the common part, the faces cross, and the piece is cut in two along
    the line where it is zero), its part of
    the piece is its visible area, and the rest of the piece (``piece \ face``:
    one convex piece outside each of its edges, inside the ones before) goes
    back on the stack. Adds each candidate's area to ``area_out`` and writes
    the uncovered pieces' (area, centroid x, centroid y) into ``unc`` (rows,
    largest first kept), and each piece given to a candidate with ``is_mirror`` into
    ``mirror_pieces`` = (x, y, count, candidate) (their count in the candidate
    array's last entry). ``work`` = (stack x, stack y, stack counts, scratch (10, _MAXV))
    are buffers (:func:`work_buffers`). Returns (uncovered area, number of uncovered pieces, ok).
    """
    m = nq.shape[0]
    stack_x, stack_y, stack_n, scr = work
    ix, iy, jx, jy, tx, ty, cx, cy = scr[0], scr[1], scr[2], scr[3], scr[4], scr[5], scr[6], scr[7]
    rx_buf, ry_buf = scr[8], scr[9]
    n_sq = sx.shape[0]
    region, _, _ = _area(sx, sy, n_sq)
    eps = 1e-10 * abs(region)
    for i in range(n_sq):
        stack_x[0, i], stack_y[0, i] = sx[i], sy[i]
    stack_n[0] = n_sq
    top = 1
    uncovered = 0.0
    n_unc = 0
    for r in range(unc.shape[0]):
        unc[r, 0] = 0.0
    # the candidates' boxes, and their order: nearest at the region's centre first
    box = np.empty((m, 4))
    for j in range(m):
        box[j, 0], box[j, 1] = qx[j, : nq[j]].min(), qx[j, : nq[j]].max()
        box[j, 2], box[j, 3] = qy[j, : nq[j]].min(), qy[j, : nq[j]].max()
    _, gx, gy = _area(sx, sy, n_sq)
    near = np.empty(m)
    for j in range(m):
        near[j] = -(w[j, 0] + w[j, 1] * gx + w[j, 2] * gy)
    order = np.argsort(near)
    steps = 0
    while top > 0:
        steps += 1
        if steps > _MAXSTEPS:
            return uncovered, n_unc, False
        top -= 1
        rn = stack_n[top]
        rx, ry = rx_buf, ry_buf
        for v in range(rn):
            rx[v], ry[v] = stack_x[top, v], stack_y[top, v]
        ra, rcx, rcy = _area(rx, ry, rn)
        if ra <= eps:
            continue
        r_lo, r_hi = rx[:rn].min(), rx[:rn].max()
        s_lo, s_hi = ry[:rn].min(), ry[:rn].max()
        # a candidate that overlaps the piece
        k = -1
        ni = 0
        for jj in range(m):
            j = order[jj]
            if box[j, 0] > r_hi or box[j, 1] < r_lo or box[j, 2] > s_hi or box[j, 3] < s_lo:
                continue
            ni = _inside(rx, ry, rn, qx[j], qy[j], nq[j], tx, ty, ix, iy)
            if ni < 0:
                return uncovered, n_unc, False
            if ni >= 3:
                a_i, _, _ = _area(ix, iy, ni)
                if a_i > eps:
                    k = j
                    break
        if k < 0:
            uncovered += ra
            # keep the largest pieces' centroids
            lo = 0
            for r in range(unc.shape[0]):
                if unc[r, 0] < unc[lo, 0]:
                    lo = r
            if ra > unc[lo, 0]:
                unc[lo, 0], unc[lo, 1], unc[lo, 2] = ra, rcx, rcy
            n_unc += 1
            continue
        # replace it by a nearer one while there is one; where two faces cross inside
        # the piece, cut the piece along the line where they are equally near
        split = False
        for _it in range(m + 1):
            changed = False
            for j in range(m):
                if j == k:
                    continue
                if box[j, 0] > r_hi or box[j, 1] < r_lo or box[j, 2] > s_hi or box[j, 3] < s_lo:
                    continue
                nj = _inside(ix, iy, ni, qx[j], qy[j], nq[j], tx, ty, jx, jy)
                if nj < 0:
                    return uncovered, n_unc, False
                if nj < 3:
                    continue
                a_j, _, _ = _area(jx, jy, nj)
                if a_j <= eps:
                    continue
                g0 = w[j, 0] - w[k, 0]
                g1 = w[j, 1] - w[k, 1]
                g2 = w[j, 2] - w[k, 2]
                g_lo, g_hi = np.inf, -np.inf
                for v in range(nj):
                    g = g0 + g1 * jx[v] + g2 * jy[v]
                    g_lo, g_hi = min(g_lo, g), max(g_hi, g)
                tol = 1e-12 * (abs(w[j, 0]) + abs(w[k, 0]))
                if g_hi <= tol and (g_lo < -tol or prio[j] < prio[k]):
                    continue  # j is behind k over their common part (or level, and earlier)
                if g_lo >= -tol:
                    k = j
                    ni = _inside(rx, ry, rn, qx[k], qy[k], nq[k], tx, ty, ix, iy)
                    if ni < 0:
                        return uncovered, n_unc, False
                    changed = True
                    break
                # g = 0 on the line through -g0 (g1, g2) / |g|^2 along (-g2, g1)
                gg = g1 * g1 + g2 * g2
                lx, ly = -g0 * g1 / gg, -g0 * g2 / gg
                for keep in (True, False):
                    nh = _clip(rx, ry, rn, lx, ly, lx - g2, ly + g1, keep, tx, ty)
                    if nh < 0 or top >= _MAXP:
                        return uncovered, n_unc, False
                    if nh >= 3:
                        for v in range(nh):
                            stack_x[top, v], stack_y[top, v] = tx[v], ty[v]
                        stack_n[top] = nh
                        top += 1
                split = True
                break
            if split or not changed:
                break
        if split:
            continue
        a_k, _, _ = _area(ix, iy, ni)
        area_out[k] += a_k
        if is_mirror[k]:
            mp_x, mp_y, mp_n, mp_k = mirror_pieces
            n_mp = mp_k[-1]
            if n_mp >= mp_k.shape[0] - 1:
                return uncovered, n_unc, False
            for v in range(ni):
                mp_x[n_mp, v], mp_y[n_mp, v] = ix[v], iy[v]
            mp_n[n_mp] = ni
            mp_k[n_mp] = k
            mp_k[-1] = n_mp + 1
        # the rest: outside each edge of face k, inside the edges before it
        cn = rn
        for i in range(rn):
            cx[i], cy[i] = rx[i], ry[i]
        nk = nq[k]
        for e in range(nk):
            f = e + 1 if e + 1 < nk else 0
            no = _clip(cx, cy, cn, qx[k, e], qy[k, e], qx[k, f], qy[k, f], False, tx, ty)
            if no < 0:
                return uncovered, n_unc, False
            if no >= 3:
                a_o, _, _ = _area(tx, ty, no)
                if a_o > eps:
                    if top >= _MAXP:
                        return uncovered, n_unc, False
                    for i in range(no):
                        stack_x[top, i], stack_y[top, i] = tx[i], ty[i]
                    stack_n[top] = no
                    top += 1
            cn = _clip(cx, cy, cn, qx[k, e], qy[k, e], qx[k, f], qy[k, f], True, tx, ty)
            if cn < 3:
                break
            for i in range(cn):
                cx[i], cy[i] = tx[i], ty[i]
    return uncovered, n_unc, True


@njit(cache=True, nogil=True, error_model="numpy")
def column_faces(
    tri, c, b, e1, e2, z_near, jac, uv0, pitch, n_rows, n_cols, t_box
):  # pragma: no cover - numba
    """The faces whose image meets each row of SPADs (compressed rows over ``n_rows``).

    A face whose three vertices lie in front of the near plane and beyond one
    side of ``t_box`` (t1 lo, hi, t2 lo, hi: the array's image and margin) is
    passed over; the others are projected (:func:`project_face`) and their
    bounding box mapped to the sensor (``uv = uv0 + jac t``). Returns
    ``row_ptr`` (n_rows + 1) and, per entry, the face, its box on the sensor
    (x0, x1, y0, y1) [m] and its nearest distance along ``b`` [m]; and every
    face's projected polygon (``poly_x``, ``poly_y`` (nf, 6), ``poly_n``: 0 if
    passed over or behind).
    """
    nf = tri.shape[0]
    ps = np.empty((8, 8))
    poly_x = np.empty((nf, 6))
    poly_y = np.empty((nf, 6))
    poly_n = np.zeros(nf, np.int64)
    r01 = np.full((nf, 2), -1, np.int64)
    box = np.empty((nf, 4))
    zmin = np.empty(nf)
    counts = np.zeros(n_rows + 1, np.int64)
    no_clip = np.zeros(3)
    for f in range(nf):
        front = True
        out_lo1 = out_hi1 = out_lo2 = out_hi2 = True
        for v in range(3):
            x0 = tri[f, v, 0] - c[0]
            x1 = tri[f, v, 1] - c[1]
            x2 = tri[f, v, 2] - c[2]
            z = x0 * b[0] + x1 * b[1] + x2 * b[2]
            if z < z_near:
                front = False
                break
            u1 = (x0 * e1[0] + x1 * e1[1] + x2 * e1[2]) / z
            u2 = (x0 * e2[0] + x1 * e2[1] + x2 * e2[2]) / z
            out_lo1 &= u1 < t_box[0]
            out_hi1 &= u1 > t_box[1]
            out_lo2 &= u2 < t_box[2]
            out_hi2 &= u2 > t_box[3]
        if front and (out_lo1 or out_hi1 or out_lo2 or out_hi2):
            continue
        qx, qy = poly_x[f], poly_y[f]
        n = project_face(tri[f], c, b, e1, e2, z_near, no_clip, -1.0, qx, qy, ps)
        if n < 3:
            continue
        poly_n[f] = n
        x_lo, x_hi, y_lo, y_hi = np.inf, -np.inf, np.inf, -np.inf
        for v in range(n):
            ux = uv0[0] + jac[0, 0] * qx[v] + jac[0, 1] * qy[v]
            uy = uv0[1] + jac[1, 0] * qx[v] + jac[1, 1] * qy[v]
            x_lo, x_hi = min(x_lo, ux), max(x_hi, ux)
            y_lo, y_hi = min(y_lo, uy), max(y_hi, uy)
        ca = math.floor(x_lo / pitch + 0.5 * n_cols)
        cb = math.floor(x_hi / pitch + 0.5 * n_cols)
        ra = math.floor(y_lo / pitch + 0.5 * n_rows)
        rb = math.floor(y_hi / pitch + 0.5 * n_rows)
        if cb < 0 or ca >= n_cols or rb < 0 or ra >= n_rows:
            continue
        ra, rb = max(ra, 0), min(rb, n_rows - 1)
        r01[f, 0], r01[f, 1] = ra, rb
        box[f, 0], box[f, 1], box[f, 2], box[f, 3] = x_lo, x_hi, y_lo, y_hi
        z = np.inf
        for v in range(3):
            z = min(z, (tri[f, v, 0] - c[0]) * b[0] + (tri[f, v, 1] - c[1]) * b[1]
                    + (tri[f, v, 2] - c[2]) * b[2])  # fmt: skip
        zmin[f] = max(z, z_near)
        for r in range(ra, rb + 1):
            counts[r + 1] += 1
    row_ptr = np.cumsum(counts)
    fill = row_ptr[:-1].copy()
    n_e = row_ptr[-1]
    row_face = np.empty(n_e, np.int64)
    row_box = np.empty((n_e, 4))
    row_zmin = np.empty(n_e)
    for f in range(nf):
        if r01[f, 0] < 0:
            continue
        for r in range(r01[f, 0], r01[f, 1] + 1):
            e = fill[r]
            row_face[e] = f
            for x in range(4):
                row_box[e, x] = box[f, x]
            row_zmin[e] = zmin[f]
            fill[r] += 1
    return row_ptr, row_face, row_box, row_zmin, poly_x, poly_y, poly_n


@njit(cache=True, nogil=True, error_model="numpy")
def _add(cand, m, f):  # pragma: no cover - numba
    """Face ``f`` added to the candidates ``cand[:m]`` unless there or negative (m < 0: full)."""
    if m < 0 or f < 0:
        return m
    for q in range(m):
        if cand[q] == f:
            return m
    if m >= cand.shape[0]:
        return -1
    cand[m] = f
    return m + 1


@njit(cache=True, nogil=True, error_model="numpy")
def _mirror(parts, f):  # pragma: no cover - numba
    """Face ``f``'s perfect-mirror reflectance (``raycast._kernels._mirror_share``)."""
    rs = parts[f, 1]
    return rs if (rs > 0.0 and not math.isfinite(parts[f, 2])) else 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def _add_gap(gaps, piece):  # pragma: no cover - numba
    """Keep the uncovered ``piece`` (area, t) among the largest in ``gaps`` (_MAXU, 3)."""
    lo = 0
    for r in range(gaps.shape[0]):
        if gaps[r, 0] < gaps[lo, 0]:
            lo = r
    if piece[0] > gaps[lo, 0]:
        gaps[lo, 0], gaps[lo, 1], gaps[lo, 2] = piece[0], piece[1], piece[2]
    return 0


@njit(cache=True, nogil=True, error_model="numpy")
def _reflected(
    px,
    py,
    pn,
    f,
    r_face,
    r_face2,
    r_factor,
    tri,
    normal,
    parts,
    adj,
    c,
    b,
    e1,
    e2,
    z_near,
    final,
    gap_area,
    gaps,
    work,
    ps,
):  # pragma: no cover - numba
    r"""The integral over the convex piece ``px, py[:pn]`` of mirror face ``f``'s image of
    what it reflects (the radiance factor behind the mirror, before its reflectance).

    The reflection is the scene mirrored in the face's plane and seen from ``c``
    through the piece: the candidates are the second faces of this SPAD's rays
    that met a mirror in that plane first and the faces that share an edge with
    them (``adj``), mirrored (vertices, plane) and cut to
    the far side of the plane, and their visible areas come from
    :func:`visible_areas` on the piece. Each counts :math:`\rho_d/\pi`, or for
    a mirror again the mean factor its rays found beyond it. What is left
    uncovered is a gap (into ``gaps`` when larger than ``gap_area`` and not
    ``final``), else sky if one of those rays escaped after the mirror, else the
    covered part's mean. Returns (integral, ok).
    """
    n0, n1, n2 = normal[f, 0], normal[f, 1], normal[f, 2]
    p0 = tri[f, 0]
    side = n0 * (c[0] - p0[0]) + n1 * (c[1] - p0[1]) + n2 * (c[2] - p0[2])
    sgn = -1.0 if side > 0.0 else 1.0
    clip_n = np.array([sgn * n0, sgn * n1, sgn * n2])
    clip_d = clip_n[0] * p0[0] + clip_n[1] * p0[1] + clip_n[2] * p0[2]
    cand = np.empty(_MAXC, np.int64)
    m = 0
    escaped = False
    for e in range(r_face.shape[0]):
        g = r_face[e]
        if g < 0 or _mirror(parts, g) <= 0.0:
            continue
        dot = normal[g, 0] * n0 + normal[g, 1] * n1 + normal[g, 2] * n2
        off = (
            (tri[g, 0, 0] - p0[0]) * n0 + (tri[g, 0, 1] - p0[1]) * n1 + (tri[g, 0, 2] - p0[2]) * n2
        )
        if abs(abs(dot) - 1.0) > 1e-9 or abs(off) > 1e-6:
            continue
        if r_face2[e] == -1:
            escaped = True
        m = _add(cand, m, r_face2[e])
    n_seen = m
    for q in range(n_seen):  # and their edge neighbours (the rest of a closed mesh's side)
        for k in range(3):
            m = _add(cand, m, adj[cand[q], k])
    if m < 0:
        return 0.0, False
    # the candidates mirrored
    mirrored = np.empty((m, 3, 3))
    m_normal = np.empty((m, 3))
    for q in range(m):
        h = cand[q]
        for v in range(3):
            dist = ((tri[h, v, 0] - p0[0]) * n0 + (tri[h, v, 1] - p0[1]) * n1
                    + (tri[h, v, 2] - p0[2]) * n2)  # fmt: skip
            mirrored[q, v, 0] = tri[h, v, 0] - 2.0 * dist * n0
            mirrored[q, v, 1] = tri[h, v, 1] - 2.0 * dist * n1
            mirrored[q, v, 2] = tri[h, v, 2] - 2.0 * dist * n2
        dn = normal[h, 0] * n0 + normal[h, 1] * n1 + normal[h, 2] * n2
        m_normal[q, 0] = normal[h, 0] - 2.0 * dn * n0
        m_normal[q, 1] = normal[h, 1] - 2.0 * dn * n1
        m_normal[q, 2] = normal[h, 2] - 2.0 * dn * n2
    sx = px[:pn].copy()
    sy = py[:pn].copy()
    region, _, _ = _area(sx, sy, pn)
    qx = np.empty((max(m, 1), _MAXV))
    qy = np.empty((max(m, 1), _MAXV))
    nq = np.empty(max(m, 1), np.int64)
    index = np.arange(m)
    kept = 0
    scr = work[3]
    tx, ty, ux, uy = scr[0], scr[1], scr[2], scr[3]
    for q in range(m):
        n = project_face(mirrored[q], c, b, e1, e2, z_near, clip_n, clip_d, qx[kept], qy[kept], ps)
        if n < 3:
            continue
        ni = _inside(sx, sy, pn, qx[kept], qy[kept], n, tx, ty, ux, uy)
        if ni < 3:
            continue
        a_i, _, _ = _area(ux, uy, ni)
        if a_i <= 1e-12 * region:
            continue
        nq[kept] = n
        index[kept] = q
        kept += 1
    w = np.empty((kept, 3))
    prio = np.empty(kept, np.int64)
    for q in range(kept):
        inverse_depth(m_normal[index[q]], mirrored[index[q], 0], c, b, e1, e2, w[q])
        prio[q] = cand[index[q]]
    areas = np.zeros(kept)
    unc = np.zeros((_MAXU, 3))
    none = np.zeros(kept, np.bool_)
    dummy = (
        np.empty((1, _MAXV)),
        np.empty((1, _MAXV)),
        np.empty(1, np.int64),
        np.zeros(2, np.int64),
    )
    uncovered, _n_unc, ok = visible_areas(sx, sy, qx[:kept], qy[:kept], nq[:kept], w, prio, none,
                                          areas, unc, dummy, work)  # fmt: skip
    if not ok:
        return 0.0, False
    value = 0.0
    covered = 0.0
    for q in range(kept):
        if areas[q] <= 0.0:
            continue
        h = cand[index[q]]
        fh = parts[h, 0] * _INV_PI
        if _mirror(parts, h) > 0.0:
            s_sum, s_n = 0.0, 0
            for e in range(r_face.shape[0]):
                g = r_face[e]
                if r_face2[e] == h and g >= 0 and _mirror(parts, g) > 0.0:
                    s_sum += (r_factor[e] - parts[g, 0] * _INV_PI) / _mirror(parts, g)
                    s_n += 1
            if s_n > 0:
                fh = s_sum / s_n
        value += areas[q] * fh
        covered += areas[q]
    if uncovered > 1e-9 * region:
        gap = False
        if not final:
            for r in range(_MAXU):
                if unc[r, 0] > gap_area:
                    _add_gap(gaps, unc[r])
                    gap = True
        if not gap and not escaped and covered > 0.0:
            value += uncovered * value / covered
    return value, True


@njit(cache=True, nogil=True, error_model="numpy")
def coverage_column(
    n_rows,
    n_cols,
    n_g,
    face,
    face2,
    factor,
    hit_z,
    ex_ptr,
    ex_face,
    ex_face2,
    ex_factor,
    ex_z,
    todo,
    final,
    tri,
    normal,
    parts,
    adj,
    row_ptr,
    row_face,
    row_box,
    row_zmin,
    poly_x,
    poly_y,
    poly_n,
    pitch,
    c,
    b,
    e1,
    e2,
    corners,
    z_near,
    gap_fraction,
    out,
    status,
    gaps,
):  # pragma: no cover - numba
    r"""Each SPAD's mean radiance factor over its image (``raycast.coverage``).

    ``face``, ``face2``, ``factor`` and ``hit_z`` (nx, ny) are the first and
    second face (-1: none; -2: no mirror first), the radiance factor and the
    first hit's distance along ``b`` of the grid rays, ``n_g`` per pitch across,
    over the array and a margin of one pitch; ``ex_ptr`` (n_spad + 1) indexes
    each SPAD's extra rays (``ex_*``: traced into its uncovered pieces). For
    SPAD (row, col) in ``todo`` the candidates are the first faces of the rays
    of its 3 x 3 pitches and its extra rays, and the faces of its row
    (``row_*``: :func:`column_faces`) whose box on the sensor meets it and
    that come nearer than the farthest of those hits. If every ray sees one
    factor and no other candidate of another factor overlaps the SPAD's
    image, that is its mean (``UNIFORM``). Otherwise the mean is
    :math:`\sum_k a_k f_k / A` over the candidates' visible areas :math:`a_k`
    (:func:`visible_areas`) in its image ``corners`` (n_spad, 4, 2) of area
    :math:`A`, with :math:`f_k = \rho_{d,k}/\pi`, plus for a mirror its
    reflectance times what it reflects over its pieces (:func:`_reflected`).
    Uncovered pieces (of the image or of a reflection) larger than
    ``gap_fraction`` A are reported in ``gaps`` (n_spad, _MAXU, 3: area, t)
    unless ``final`` (``GAPS``); else the image's uncovered area is sky (factor
    0) if a ray around the SPAD escaped (``SKY``), or takes the mean of the
    covered area (``EXACT``). A SPAD with more than _MAXC candidates or pieces
    is ``FAILED`` (the caller takes a grid of rays). Writes ``out`` (the mean
    factor) and ``status``.
    """
    n_spad = n_rows * n_cols
    qx = np.empty((_MAXC, _MAXV))
    qy = np.empty((_MAXC, _MAXV))
    nq = np.empty(_MAXC, np.int64)
    cand = np.empty(_MAXC, np.int64)
    unc = np.zeros((_MAXU, 3))
    mp_x = np.empty((_MAXP, _MAXV))
    mp_y = np.empty((_MAXP, _MAXV))
    mp_n = np.empty(_MAXP, np.int64)
    mp_k = np.zeros(_MAXP + 1, np.int64)
    work, ps = work_buffers()
    n_ray_max = 9 * n_g * n_g + ex_face.shape[0]
    r_face = np.empty(n_ray_max, np.int64)
    r_face2 = np.empty(n_ray_max, np.int64)
    r_factor = np.empty(n_ray_max)
    for i in range(n_spad):
        if not todo[i]:
            continue
        row, col = i // n_cols, i % n_cols
        sx = corners[i, :, 0].copy()
        sy = corners[i, :, 1].copy()
        square, _, _ = _area(sx, sy, 4)
        a0, a1 = col * n_g, (col + 3) * n_g  # the margin is one pitch: SPAD col -> cells col + 1
        b0, b1 = row * n_g, (row + 3) * n_g
        f_ref = factor[a0 + n_g, b0 + n_g]
        uniform = True
        escaped = False
        z_max = 0.0
        m = 0
        for a in range(a0, a1):
            for bb in range(b0, b1):
                if factor[a, bb] != f_ref:
                    uniform = False
                if face[a, bb] < 0:
                    escaped = True
                z_max = max(z_max, hit_z[a, bb])
                m = _add(cand, m, face[a, bb])
        for e in range(ex_ptr[i], ex_ptr[i + 1]):
            if ex_factor[e] != f_ref:
                uniform = False
            if ex_face[e] < 0:
                escaped = True
            z_max = max(z_max, ex_z[e])
            m = _add(cand, m, ex_face[e])
        n_seen = m
        # and every face whose image meets the SPAD's row and column and which comes
        # nearer than the farthest of these rays' hits (a face beyond it shows only
        # through a gap, which a gap ray finds)
        x0 = (col - 0.5 * n_cols) * pitch
        y0 = (row - 0.5 * n_rows) * pitch
        for e in range(row_ptr[row], row_ptr[row + 1]):
            bx = row_box[e]
            if bx[0] > x0 + pitch or bx[1] < x0 or bx[2] > y0 + pitch or bx[3] < y0:
                continue
            if row_zmin[e] >= z_max:
                continue
            f = row_face[e]
            if uniform and n_seen > 0:
                known = False
                for q in range(n_seen):
                    if cand[q] == f:
                        known = True
                        break
                if not known and (_mirror(parts, f) > 0.0 or parts[f, 0] * _INV_PI != f_ref):
                    scr = work[3]
                    ni = _inside(sx, sy, 4, poly_x[f], poly_y[f],
                                 poly_n[f], scr[0], scr[1], scr[2], scr[3])  # fmt: skip
                    if ni >= 3:
                        a_i, _, _ = _area(scr[2], scr[3], ni)
                        if abs(a_i) > 1e-10 * square:
                            uniform = False
            m = _add(cand, m, f)
        if uniform:
            out[i] = f_ref
            status[i] = UNIFORM
            continue
        if m < 0:
            status[i] = FAILED
            continue
        # project them; keep those that overlap the SPAD's image
        region = square
        scr = work[3]
        kept = 0
        for q in range(m):
            f = cand[q]
            n = poly_n[f]
            if n < 3:
                continue
            ni = _inside(sx, sy, 4, poly_x[f], poly_y[f], n, scr[0], scr[1], scr[2], scr[3])
            if ni < 3:
                continue
            a_i, _, _ = _area(scr[2], scr[3], ni)
            if a_i <= 1e-12 * region:
                continue
            for v in range(n):
                qx[kept, v], qy[kept, v] = poly_x[f, v], poly_y[f, v]
            nq[kept] = n
            cand[kept] = f
            kept += 1
        areas = np.zeros(kept)
        k_w = np.empty((kept, 3))
        is_mirror = np.zeros(kept, np.bool_)
        for q in range(kept):
            inverse_depth(normal[cand[q]], tri[cand[q], 0], c, b, e1, e2, k_w[q])
            is_mirror[q] = _mirror(parts, cand[q]) > 0.0
        mp_k[-1] = 0
        uncovered, n_unc, ok = visible_areas(
            sx, sy, qx[:kept], qy[:kept], nq[:kept], k_w, cand[:kept], is_mirror, areas, unc,
            (mp_x, mp_y, mp_n, mp_k), work,
        )  # fmt: skip
        if not ok:
            status[i] = FAILED
            continue
        # this SPAD's rays, flat: first and second face, factor
        n_r = 0
        for a in range(a0, a1):
            for bb in range(b0, b1):
                r_face[n_r], r_face2[n_r], r_factor[n_r] = face[a, bb], face2[a, bb], factor[a, bb]
                n_r += 1
        for e in range(ex_ptr[i], ex_ptr[i + 1]):
            r_face[n_r], r_face2[n_r], r_factor[n_r] = ex_face[e], ex_face2[e], ex_factor[e]
            n_r += 1
        n_gap = 0
        for r in range(_MAXU):
            gaps[i, r, 0] = 0.0
        if not final:
            for r in range(_MAXU):
                if unc[r, 0] > gap_fraction * region:
                    n_gap = _add_gap(gaps[i], unc[r])
        # the direct faces' terms; a mirror's reflection over its pieces
        total = 0.0
        covered = 0.0
        for q in range(kept):
            if areas[q] <= 0.0:
                continue
            total += areas[q] * parts[cand[q], 0] * _INV_PI
            covered += areas[q]
        for piece in range(mp_k[-1]):
            f = cand[mp_k[piece]]
            value, ok = _reflected(
                mp_x[piece], mp_y[piece], mp_n[piece], f, r_face[:n_r], r_face2[:n_r],
                r_factor[:n_r], tri, normal, parts, adj, c, b, e1, e2, z_near, final,
                gap_fraction * region, gaps[i], work, ps,
            )  # fmt: skip
            if not ok:
                break
            total += _mirror(parts, f) * value
        if not ok:
            status[i] = FAILED
            continue
        n_gap = 0
        for r in range(_MAXU):
            if gaps[i, r, 0] > 0.0:
                n_gap += 1
        if n_gap > 0:
            status[i] = GAPS
            continue
        if uncovered > 1e-9 * region and not escaped and covered > 0.0:
            out[i] = total / covered
            status[i] = EXACT
        else:
            out[i] = total / region
            status[i] = SKY if uncovered > 1e-9 * region else EXACT
    return out
