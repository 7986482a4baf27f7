"""numba kernels of raycast: the per-ray math between Embree queries.

Embree finds which mesh each ray meets; everything else a ray does in the
instrument (exact surface intersection, aperture and hole tests, reflection,
the ideal lens, the sequence bookkeeping) runs here, compiled and without the
GIL, so that worker threads overlap. The numpy methods ``interact`` of the
classes in :mod:`raycast.elements` are the readable reference of the same
equations; ``tests/raycast/test_kernels.py`` checks that both agree.

Element parameters are packed one row per element (see ``pack_element``):

- flat mirror (``FLAT``): centre, normal, e1, e2, semi-axes a1, a2, 1 / a1, 1 / a2
- thin lens (``LENS``): centre, axis, radius, focal length
- holed paraboloid (``OAP``): vertex, local frame (3 x 3, rows), f_p, outer and hole radius

(the reciprocals save divisions in the step kernel, the hottest loop here).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from spadbase.jit import KERNEL

__all__ = [
    "FLAT",
    "LENS",
    "OAP",
    "INTERACT",
    "PASS",
    "BLOCK",
    "trace_init",
    "trace_step",
    "interact_rays",
    "pupil_rays",
    "shade_hits",
    "backward_bounce",
    "add_visible",
    "start_paths",
    "landed_sums",
]

FLAT, LENS, OAP = 0, 1, 2
INTERACT, PASS, BLOCK = 0, 1, 2
N_PARAMS = 18
_INV_PI = 1.0 / math.pi


# The element helpers take the ray as scalars and return (status, exact point,
# new direction) as a tuple, which stays in registers. Writing through a
# scratch array instead made every later parameter load a possible alias of
# that store: the step cost 44 ns per ray against ~15 ns now.


@njit(**KERNEL, inline="always")
def _flat(p, g, o0, o1, o2, d0, d1, d2):
    n0, n1, n2 = p[g, 3], p[g, 4], p[g, 5]
    denom = d0 * n0 + d1 * n1 + d2 * n2
    t = ((p[g, 0] - o0) * n0 + (p[g, 1] - o1) * n1 + (p[g, 2] - o2) * n2) / denom
    x0, x1, x2 = o0 + t * d0, o1 + t * d1, o2 + t * d2
    q0, q1, q2 = x0 - p[g, 0], x1 - p[g, 1], x2 - p[g, 2]
    u = (q0 * p[g, 6] + q1 * p[g, 7] + q2 * p[g, 8]) * p[g, 14]
    v = (q0 * p[g, 9] + q1 * p[g, 10] + q2 * p[g, 11]) * p[g, 15]
    if u * u + v * v > 1.0 or denom >= 0.0:
        return BLOCK, x0, x1, x2, d0, d1, d2
    s = 2.0 * denom
    return INTERACT, x0, x1, x2, d0 - s * n0, d1 - s * n1, d2 - s * n2


@njit(**KERNEL, inline="always")
def _lens(p, g, o0, o1, o2, d0, d1, d2):
    c0, c1, c2 = p[g, 0], p[g, 1], p[g, 2]
    denom = d0 * p[g, 3] + d1 * p[g, 4] + d2 * p[g, 5]
    t = ((c0 - o0) * p[g, 3] + (c1 - o1) * p[g, 4] + (c2 - o2) * p[g, 5]) / denom
    x0, x1, x2 = o0 + t * d0, o1 + t * d1, o2 + t * d2
    if (x0 - c0) ** 2 + (x1 - c1) ** 2 + (x2 - c2) ** 2 > p[g, 6] * p[g, 6]:
        return BLOCK, x0, x1, x2, d0, d1, d2
    # towards the focal-plane point of the direction: c + d f / |d . axis|
    scale = p[g, 7] / abs(denom)
    e0, e1, e2 = c0 + d0 * scale - x0, c1 + d1 * scale - x1, c2 + d2 * scale - x2
    inv = 1.0 / math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    return INTERACT, x0, x1, x2, e0 * inv, e1 * inv, e2 * inv


@njit(**KERNEL, inline="always")
def _oap(p, g, o0, o1, o2, d0, d1, d2, t_hint):
    # local coordinates: entries 3..11 of the row are the local x, y, z axes
    fp = p[g, 12]
    r0, r1, r2 = o0 - p[g, 0], o1 - p[g, 1], o2 - p[g, 2]
    ol0 = r0 * p[g, 3] + r1 * p[g, 4] + r2 * p[g, 5]
    ol1 = r0 * p[g, 6] + r1 * p[g, 7] + r2 * p[g, 8]
    ol2 = r0 * p[g, 9] + r1 * p[g, 10] + r2 * p[g, 11]
    dl0 = d0 * p[g, 3] + d1 * p[g, 4] + d2 * p[g, 5]
    dl1 = d0 * p[g, 6] + d1 * p[g, 7] + d2 * p[g, 8]
    dl2 = d0 * p[g, 9] + d1 * p[g, 10] + d2 * p[g, 11]
    a = dl0 * dl0 + dl1 * dl1
    b = 2.0 * (ol0 * dl0 + ol1 * dl1) - 4.0 * fp * dl2
    c = ol0 * ol0 + ol1 * ol1 - 4.0 * fp * ol2
    disc = b * b - 4.0 * a * c
    if disc < 0.0:  # misses the exact surface (grazed the mesh's chords): passes by
        return PASS, o0 + t_hint * d0, o1 + t_hint * d1, o2 + t_hint * d2, d0, d1, d2
    q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    t1 = q / a if abs(a) > 1e-15 else math.inf
    t2 = c / q if q != 0.0 else -c / b
    t = t1 if abs(t1 - t_hint) < abs(t2 - t_hint) else t2
    pl0, pl1, pl2 = ol0 + t * dl0, ol1 + t * dl1, ol2 + t * dl2
    x0 = p[g, 0] + pl0 * p[g, 3] + pl1 * p[g, 6] + pl2 * p[g, 9]
    x1 = p[g, 1] + pl0 * p[g, 4] + pl1 * p[g, 7] + pl2 * p[g, 10]
    x2 = p[g, 2] + pl0 * p[g, 5] + pl1 * p[g, 8] + pl2 * p[g, 11]
    # radius from the mirror's axis, squared (libm's hypot costs as much as the rest)
    rx = pl0 - 2.0 * fp
    rho2 = rx * rx + pl1 * pl1
    if rho2 < p[g, 14] * p[g, 14] or rho2 > p[g, 13] * p[g, 13]:
        return PASS, x0, x1, x2, d0, d1, d2
    # reflect about the unnormalised normal N = (-x / 2 f_p, -y / 2 f_p, 1):
    # d - 2 (d.N) / (N.N) N, which saves a square root on the critical path
    h = -0.5 / fp
    n0, n1 = pl0 * h, pl1 * h
    dn = dl0 * n0 + dl1 * n1 + dl2
    if dn >= 0.0:
        return BLOCK, x0, x1, x2, d0, d1, d2
    k = 2.0 * dn / (n0 * n0 + n1 * n1 + 1.0)
    s0, s1, s2 = dl0 - k * n0, dl1 - k * n1, dl2 - k
    return (
        INTERACT,
        x0,
        x1,
        x2,
        s0 * p[g, 3] + s1 * p[g, 6] + s2 * p[g, 9],
        s0 * p[g, 4] + s1 * p[g, 7] + s2 * p[g, 10],
        s0 * p[g, 5] + s1 * p[g, 8] + s2 * p[g, 11],
    )


@njit(**KERNEL, inline="always")
def _interact(etype, p, g, o0, o1, o2, d0, d1, d2, t_hint):
    """Ray meets element ``g``: (status, exact point x3, new direction x3)."""
    if etype == FLAT:
        return _flat(p, g, o0, o1, o2, d0, d1, d2)
    if etype == LENS:
        return _lens(p, g, o0, o1, o2, d0, d1, d2)
    return _oap(p, g, o0, o1, o2, d0, d1, d2, t_hint)


@njit(**KERNEL)
def interact_rays(etype, params, o, d, t_hint):
    """Vectorised :func:`_interact` of one element (for tests and the reference check)."""
    n = o.shape[0]
    status = np.empty(n, np.int64)
    point = np.empty((n, 3))
    direction = np.empty((n, 3))
    rows = params.reshape(1, -1)
    for i in range(n):
        s, x0, x1, x2, e0, e1, e2 = _interact(
            etype, rows, 0, o[i, 0], o[i, 1], o[i, 2], d[i, 0], d[i, 1], d[i, 2], t_hint[i]
        )
        status[i] = s
        point[i, 0], point[i, 1], point[i, 2] = x0, x1, x2
        direction[i, 0], direction[i, 1], direction[i, 2] = e0, e1, e2
    return status, point, direction


def trace_init(origins, directions, shift):
    """Result and state arrays of ``Instrument.trace`` for rays (origins, directions).

    Returns (res_o, res_d, res_tp, res_alive, res_spad, ids, o, d, tp, stage,
    last, o32, d32): see :func:`trace_step`. Plain numpy, not a kernel: as a numba
    kernel its dozen allocations compiled numba's ``np.ones`` / ``np.full`` / ... for
    it alone, ~1.3 CPU-s of a first run (issue 15); the float32 copies round as the
    kernel's stores did (``astype``: round to nearest).
    """
    n = origins.shape[0]
    # written where a ray leaves alive; left unset (and untouched by the OS) elsewhere
    res_o = np.empty((n, 3))
    res_d = np.empty((n, 3))
    return (
        res_o,
        res_d,
        np.ones(n),
        np.zeros(n, np.bool_),
        np.full(n, -1, np.int64),
        np.arange(n, dtype=np.int64),
        np.array(origins, np.float64, order="C"),
        np.array(directions, np.float64, order="C"),
        np.ones(n),
        np.zeros(n, np.int64),
        np.full(n, -1, np.int64),
        np.ascontiguousarray((origins - shift).astype(np.float32)),
        np.ascontiguousarray(directions.astype(np.float32)),
    )


@njit(**KERNEL, inline="always")
def _sensor_spad(sensor, o0, o1, o2, d0, d1, d2):
    """SPAD index where the ray meets the sensor plane (-1 outside the array or behind).

    ``sensor`` packs centre, normal, u, v, pitch, n_cols, n_rows
    (``SensorPlane.land`` is the numpy reference, with the same divisions).
    """
    dn = d0 * sensor[3] + d1 * sensor[4] + d2 * sensor[5]
    t = (
        (sensor[0] - o0) * sensor[3] + (sensor[1] - o1) * sensor[4] + (sensor[2] - o2) * sensor[5]
    ) / dn
    if not t > 0.0:
        return -1
    q0, q1, q2 = o0 + t * d0 - sensor[0], o1 + t * d1 - sensor[1], o2 + t * d2 - sensor[2]
    n_cols, n_rows = sensor[13], sensor[14]
    col = math.floor((q0 * sensor[6] + q1 * sensor[7] + q2 * sensor[8]) / sensor[12] + 0.5 * n_cols)
    row = math.floor(
        (q0 * sensor[9] + q1 * sensor[10] + q2 * sensor[11]) / sensor[12] + 0.5 * n_rows
    )
    if 0 <= col < n_cols and 0 <= row < n_rows:
        return int(row * n_cols + col)
    return -1


@njit(**KERNEL)
def trace_step(
    m,
    geom,
    t,
    ids,
    o,
    d,
    tp,
    stage,
    last,
    o32,
    d32,
    shift,
    res_o,
    res_d,
    res_tp,
    res_alive,
    res_spad,
    sensor,
    etypes,
    params,
    element_throughput,
    expected,
    n_sequence,
    chord_m,
    restart_m,
):
    """Advance the first ``m`` rays of the compacted state by one Embree hit.

    The state (``ids`` into the caller's rays, float64 ``o``, ``d``, throughput
    ``tp``, sequence ``stage``, ``last`` element met) holds only rays still in
    the instrument. A miss ends the ray (alive if it met the whole sequence);
    a re-hit of the element just interacted with closer than ``chord_m`` is
    the mesh's chord error and is stepped over; otherwise the element
    decides: pass (hole, beside the aperture), block, or interact, which must
    be the next element of the sequence (``Instrument.trace``).

    Rays that leave alive are written to ``res_*[ids]``, with the SPAD they
    land on in ``res_spad`` when a ``sensor`` is packed (:func:`_sensor_spad`;
    empty: none). The others are moved to the front of the state (in order,
    in place) and their next query to ``o32`` (minus ``shift``) and ``d32``.
    Returns how many remain.
    """
    land = sensor.shape[0] > 0
    w = 0
    for j in range(m):
        i = ids[j]
        g = geom[j]
        o0, o1, o2 = o[j, 0], o[j, 1], o[j, 2]
        d0, d1, d2 = d[j, 0], d[j, 1], d[j, 2]
        tpj, st, ls = tp[j], stage[j], last[j]
        if g < 0:
            if st == n_sequence:  # left after the whole sequence
                res_alive[i] = True
                res_o[i, 0], res_o[i, 1], res_o[i, 2] = o0, o1, o2
                res_d[i, 0], res_d[i, 1], res_d[i, 2] = d0, d1, d2
                res_tp[i] = tpj
                if land:
                    res_spad[i] = _sensor_spad(sensor, o0, o1, o2, d0, d1, d2)
            continue
        if g == ls and t[j] < chord_m:
            s = t[j] + restart_m
            o0, o1, o2 = o0 + s * d0, o1 + s * d1, o2 + s * d2
            ls = -1
        else:
            # explicit dispatch: measured 2x faster than through _interact
            e = etypes[g]
            if e == FLAT:
                status, x0, x1, x2, d0, d1, d2 = _flat(params, g, o0, o1, o2, d0, d1, d2)
            elif e == LENS:
                status, x0, x1, x2, d0, d1, d2 = _lens(params, g, o0, o1, o2, d0, d1, d2)
            else:
                status, x0, x1, x2, d0, d1, d2 = _oap(params, g, o0, o1, o2, d0, d1, d2, t[j])
            if status == BLOCK:
                continue
            if status == INTERACT:
                if expected[st] != g:  # out of sequence: absorbed by the housing
                    continue
                tpj *= element_throughput[g]
                st += 1
                ls = g
            else:
                ls = -1
            o0, o1, o2 = x0 + restart_m * d0, x1 + restart_m * d1, x2 + restart_m * d2
        ids[w] = i
        o[w, 0], o[w, 1], o[w, 2] = o0, o1, o2
        d[w, 0], d[w, 1], d[w, 2] = d0, d1, d2
        tp[w], stage[w], last[w] = tpj, st, ls
        o32[w, 0], o32[w, 1], o32[w, 2] = o0 - shift[0], o1 - shift[1], o2 - shift[2]
        d32[w, 0], d32[w, 1], d32[w, 2] = d0, d1, d2
        w += 1
    return w


@njit(**KERNEL)
def pupil_rays(u, centre, radius, e1, e2, b, uv0, inv, half, approach_m):
    """Receiver rays from four uniforms each (see ``estimator._sample_pupil_rays``).

    Returns pupil points q, instrument entry points q + approach d, unit scene
    directions d and the measure (area x projected solid angle) of each ray.
    """
    n = u.shape[0]
    q = np.empty((n, 3))
    start = np.empty((n, 3))
    d = np.empty((n, 3))
    measure = np.empty(n)
    area = (
        math.pi
        * radius
        * radius
        * 4.0
        * half[0]
        * half[1]
        * abs(inv[0, 0] * inv[1, 1] - inv[0, 1] * inv[1, 0])
    )
    for i in range(n):
        rho = radius * math.sqrt(u[i, 0])
        # cos and sin of phi = 2 pi u1 from one libm call (each costs ~13 ns);
        # (1 - c)(1 + c) avoids the cancellation of 1 - c^2 (the error left near
        # c = +-1 is that of c itself, ~1e-16 / |sin phi| of the radius)
        c = math.cos(2.0 * math.pi * u[i, 1])
        s = math.sqrt((1.0 - c) * (1.0 + c))
        a1, a2 = rho * c, rho * (s if u[i, 1] < 0.5 else -s)
        s0 = (2.0 * u[i, 2] - 1.0) * half[0] - uv0[0]
        s1 = (2.0 * u[i, 3] - 1.0) * half[1] - uv0[1]
        t1 = inv[0, 0] * s0 + inv[0, 1] * s1
        t2 = inv[1, 0] * s0 + inv[1, 1] * s1
        norm = math.sqrt(1.0 + t1 * t1 + t2 * t2)
        for k in range(3):
            q[i, k] = centre[k] + a1 * e1[k] + a2 * e2[k]
            d[i, k] = (b[k] + t1 * e1[k] + t2 * e2[k]) / norm
            start[i, k] = q[i, k] + approach_m * d[i, k]
        # d(omega) cos = dt1 dt2 / (1 + |t|^2)^2
        measure[i] = area / (1.0 + t1 * t1 + t2 * t2) ** 2
    return q, start, d, measure


@njit(**KERNEL, inline="always")
def _phong(cos_a, exponent):
    if not math.isfinite(exponent) or cos_a <= 0.0:
        return 0.0
    return (exponent + 2.0) / (2.0 * math.pi) * cos_a**exponent


@njit(**KERNEL, inline="always")
def _spot_or_line(brdf, cos_i, z, r, r2, to0, to1, to2, beam_axes, beam_par):
    """Next-event value of a Gaussian spot or a line laser at axial distance ``z`` > 0."""
    value = 0.0
    waist_m, divergence_rad = beam_par[1], beam_par[2]
    inv_w2 = 1.0 / (waist_m * waist_m + (divergence_rad * z) ** 2)
    if beam_par[0] == 0.0:  # Gaussian spot (raycast.beam.GaussianBeam.fluence)
        value = brdf * (2.0 * _INV_PI) * inv_w2 * math.exp(-2.0 * r2 * inv_w2) * cos_i
    else:  # line laser (raycast.beam.LineBeam.fluence): Gaussian across, top-hat along
        u = -(to0 * beam_axes[0, 0] + to1 * beam_axes[0, 1] + to2 * beam_axes[0, 2])
        v = -(to0 * beam_axes[1, 0] + to1 * beam_axes[1, 1] + to2 * beam_axes[1, 2])
        fan_tan = beam_par[3]
        if abs(v) <= z * fan_tan:
            f_z = (
                math.sqrt(2.0 * _INV_PI * inv_w2)
                * math.exp(-2.0 * u * u * inv_w2)
                / (2.0 * z * fan_tan)
            )
            value = brdf * f_z * (r / z) * cos_i
    return value


@njit(**KERNEL, inline="always")
def _mirror_share(f_parts, f):
    """Face ``f``'s perfect-mirror reflectance: its specular part when that part has
    an infinite Phong exponent (a mirror), else 0."""
    rs = f_parts[f, 1]
    return rs if (rs > 0.0 and not math.isfinite(f_parts[f, 2])) else 0.0


@njit(**KERNEL, inline="always")
def _face_hit(f, o0, o1, o2, d0, d1, d2, f_normal, f_p0):
    """Ray (o, d) meets face ``f``'s plane: the distance t, the point (recomputed in
    float64 on the plane), the normal turned to face the ray and the mirrored direction."""
    n0, n1, n2 = f_normal[f, 0], f_normal[f, 1], f_normal[f, 2]
    denom = d0 * n0 + d1 * n1 + d2 * n2
    t = ((f_p0[f, 0] - o0) * n0 + (f_p0[f, 1] - o1) * n1 + (f_p0[f, 2] - o2) * n2) / denom
    if denom > 0.0:  # the normal faces the ray
        n0, n1, n2 = -n0, -n1, -n2
    x0, x1, x2 = o0 + t * d0, o1 + t * d1, o2 + t * d2
    dn = d0 * n0 + d1 * n1 + d2 * n2
    m0, m1, m2 = d0 - 2.0 * dn * n0, d1 - 2.0 * dn * n1, d2 - 2.0 * dn * n2
    return t, x0, x1, x2, n0, n1, n2, m0, m1, m2


@njit(**KERNEL, inline="always")
def _shade_one(
    f, o0, o1, o2, d0, d1, d2, f_normal, f_p0, f_parts, beam_o, beam_b, beam_axes, beam_par
):
    """Ray (o, d) hits face ``f``: see :func:`shade_hits` (one hit, as a tuple)."""
    t, x0, x1, x2, n0, n1, n2, m0, m1, m2 = _face_hit(f, o0, o1, o2, d0, d1, d2, f_normal, f_p0)
    to0, to1, to2 = beam_o[0] - x0, beam_o[1] - x1, beam_o[2] - x2
    r = math.sqrt(to0 * to0 + to1 * to1 + to2 * to2)
    inv_r = 1.0 / r
    w0, w1, w2 = to0 * inv_r, to1 * inv_r, to2 * inv_r
    cos_i = n0 * w0 + n1 * w1 + n2 * w2
    cos_o = -(n0 * d0) - n1 * d1 - n2 * d2
    rd, rs, gl, rr = f_parts[f, 0], f_parts[f, 1], f_parts[f, 2], f_parts[f, 3]
    mirror = _mirror_share(f_parts, f)
    value = 0.0
    if cos_i > 0.0 and cos_o > 0.0:
        cos_s = (
            -((2.0 * cos_i * n0 - w0) * d0)
            - (2.0 * cos_i * n1 - w1) * d1
            - (2.0 * cos_i * n2 - w2) * d2
        )
        cos_r = -(w0 * d0) - w1 * d1 - w2 * d2
        brdf = rd * _INV_PI + rs * _phong(cos_s, gl) + rr * _phong(cos_r, gl)
        # axial distance of x from the emitter, then the fluence of the beam kind
        z = -(to0 * beam_b[0] + to1 * beam_b[1] + to2 * beam_b[2])
        if z > 0.0:
            # perpendicular distance from the axis, without the cancellation of r^2 - z^2
            r2 = (
                (-to0 - z * beam_b[0]) ** 2
                + (-to1 - z * beam_b[1]) ** 2
                + (-to2 - z * beam_b[2]) ** 2
            )
            if beam_par[0] == 2.0:  # flash (raycast.beam.FlashBeam.fluence): top-hat in tangent
                u = -(to0 * beam_axes[0, 0] + to1 * beam_axes[0, 1] + to2 * beam_axes[0, 2])
                v = -(to0 * beam_axes[1, 0] + to1 * beam_axes[1, 1] + to2 * beam_axes[1, 2])
                tan_x, tan_y = beam_par[1], beam_par[2]
                if abs(u) <= z * tan_x and abs(v) <= z * tan_y:
                    value = brdf * r / (4.0 * tan_x * tan_y * z * z * z) * cos_i
            else:
                value = _spot_or_line(brdf, cos_i, z, r, r2, to0, to1, to2, beam_axes, beam_par)
    return (t, x0, x1, x2, n0, n1, n2, value, w0, w1, w2, r, rd, mirror, m0, m1, m2)


@njit(**KERNEL)
def shade_hits(
    geom,
    prim,
    o,
    d,
    face_offset,
    f_normal,
    f_p0,
    f_parts,
    beam_o,
    beam_b,
    beam_axes,
    beam_par,
    offset_m,
):
    """Scene hits of receiver rays: exact point, NEE value before visibility, chains.

    The vectorised form of the per-hit arithmetic that :func:`backward_bounce`
    fuses with its bookkeeping, returning every intermediate (for tests).
    For every hit ray (``geom >= 0``) the hit is recomputed in float64 on the
    face plane; the normal faces the ray. The next-event value is
    f_r(w_beam, w_sensor) F cos(theta_i) for the beam fluence F
    (``raycast.beam``: Gaussian spot, line or flash, packed by ``kernel_params`` as
    ``beam_o, beam_b, beam_axes, beam_par``) and the BRDF of ``raycast.brdf``
    (per-face parts diffuse, specular, gloss exponent, retro in ``f_parts``).

    Returns (hit ray positions, segment length, point, normal, value, shadow
    origin, direction to the pupil, distance to it, diffuse reflectance,
    mirror reflectance (0 when no perfect-mirror part), mirrored direction).
    """
    m = 0
    for j in range(geom.shape[0]):
        if geom[j] >= 0:
            m += 1
    pos = np.empty(m, np.int64)
    seg = np.empty(m)
    x = np.empty((m, 3))
    nrm = np.empty((m, 3))
    value = np.empty(m)
    sh_o = np.empty((m, 3))
    w_in = np.empty((m, 3))
    dist = np.empty(m)
    diffuse = np.empty(m)
    mirror = np.empty(m)
    new_d = np.empty((m, 3))
    h = 0
    for j in range(geom.shape[0]):
        if geom[j] < 0:
            continue
        f = face_offset[geom[j]] + prim[j]
        (
            seg[h],
            x[h, 0],
            x[h, 1],
            x[h, 2],
            nrm[h, 0],
            nrm[h, 1],
            nrm[h, 2],
            value[h],
            w_in[h, 0],
            w_in[h, 1],
            w_in[h, 2],
            dist[h],
            diffuse[h],
            mirror[h],
            new_d[h, 0],
            new_d[h, 1],
            new_d[h, 2],
        ) = _shade_one(
            f,
            o[j, 0],
            o[j, 1],
            o[j, 2],
            d[j, 0],
            d[j, 1],
            d[j, 2],
            f_normal,
            f_p0,
            f_parts,
            beam_o,
            beam_b,
            beam_axes,
            beam_par,
        )
        for k in range(3):
            sh_o[h, k] = x[h, k] + offset_m * nrm[h, k]
        pos[h] = j
        h += 1
    return pos, seg, x, nrm, value, sh_o, w_in, dist, diffuse, mirror, new_d


@njit(**KERNEL)
def backward_bounce(
    geom,
    prim,
    o,
    d,
    ray,
    path,
    weight,
    per_ray_bg,
    face_offset,
    f_normal,
    f_p0,
    f_parts,
    beam_o,
    beam_b,
    beam_axes,
    beam_par,
    offset_m,
    shift,
):
    """One scene vertex of the backward paths (``estimator._backward``), fused.

    ``ray`` maps the batch (o, d, ``path`` from the pupil) to the chunk's rays,
    whose ``weight`` (W_0 T / n) and background sums ``per_ray_bg`` are
    indexed by ray. Each hit adds ``weight rho_d / pi`` to the background,
    queues a shadow ray (float32, minus ``shift``, up to the pupil less twice
    ``offset_m``) where the next-event value (:func:`shade_hits`) is positive,
    and continues perfect-mirror parts (the weight times the mirror reflectance).

    Returns (shadow origins, directions, lengths; the lit rays, their values and
    path lengths to the pupil; the chain's rays, path lengths, float64 origins
    and directions, and their float32 forms minus ``shift``).
    """
    m = 0
    m_chain = 0  # hits on faces with a perfect-mirror part (none in most scenes)
    for j in range(geom.shape[0]):
        if geom[j] >= 0:
            m += 1
            f = face_offset[geom[j]] + prim[j]
            if _mirror_share(f_parts, f) > 0.0:
                m_chain += 1
    sh_o32 = np.empty((m, 3), np.float32)
    sh_d32 = np.empty((m, 3), np.float32)
    sh_t32 = np.empty(m, np.float32)
    lit_ray = np.empty(m, np.int64)
    lit_value = np.empty(m)
    lit_len = np.empty(m)
    c_ray = np.empty(m_chain, np.int64)
    c_path = np.empty(m_chain)
    c_o = np.empty((m_chain, 3))
    c_d = np.empty((m_chain, 3))
    c_o32 = np.empty((m_chain, 3), np.float32)
    c_d32 = np.empty((m_chain, 3), np.float32)
    nl = 0
    nc = 0
    for j in range(geom.shape[0]):
        if geom[j] < 0:
            continue
        f = face_offset[geom[j]] + prim[j]
        (seg, x0, x1, x2, n0, n1, n2, value, w0, w1, w2, dist, diffuse, mirror, m0, m1, m2) = (
            _shade_one(
                f,
                o[j, 0],
                o[j, 1],
                o[j, 2],
                d[j, 0],
                d[j, 1],
                d[j, 2],
                f_normal,
                f_p0,
                f_parts,
                beam_o,
                beam_b,
                beam_axes,
                beam_par,
            )
        )
        r = ray[j]
        w = weight[r]
        p = path[j] + seg
        per_ray_bg[r] += w * diffuse * _INV_PI
        value *= w
        s0, s1, s2 = x0 + offset_m * n0, x1 + offset_m * n1, x2 + offset_m * n2
        if value > 0.0:
            sh_o32[nl, 0], sh_o32[nl, 1], sh_o32[nl, 2] = (
                s0 - shift[0],
                s1 - shift[1],
                s2 - shift[2],
            )
            sh_d32[nl, 0], sh_d32[nl, 1], sh_d32[nl, 2] = w0, w1, w2
            sh_t32[nl] = dist - 2.0 * offset_m
            lit_ray[nl], lit_value[nl], lit_len[nl] = r, value, p + dist
            nl += 1
        if mirror > 0.0:
            weight[r] = w * mirror
            c_ray[nc], c_path[nc] = r, p
            c_o[nc, 0], c_o[nc, 1], c_o[nc, 2] = s0, s1, s2
            c_d[nc, 0], c_d[nc, 1], c_d[nc, 2] = m0, m1, m2
            c_o32[nc, 0], c_o32[nc, 1], c_o32[nc, 2] = s0 - shift[0], s1 - shift[1], s2 - shift[2]
            c_d32[nc, 0], c_d32[nc, 1], c_d32[nc, 2] = m0, m1, m2
            nc += 1
    return (
        sh_o32[:nl],
        sh_d32[:nl],
        sh_t32[:nl],
        lit_ray[:nl],
        lit_value[:nl],
        lit_len[:nl],
        c_ray[:nc],
        c_path[:nc],
        c_o[:nc],
        c_d[:nc],
        c_o32[:nc],
        c_d32[:nc],
    )


@njit(**KERNEL)
def add_visible(blocked, lit_ray, lit_value, lit_len, spad, per_ray_signal, c_m_s):
    """Add the unblocked next-event values to their rays; their (SPAD, delay, value)."""
    n = 0
    for j in range(blocked.shape[0]):
        if not blocked[j]:
            n += 1
    out_spad = np.empty(n, np.int32)
    out_delay = np.empty(n)
    out_value = np.empty(n)
    k = 0
    for j in range(blocked.shape[0]):
        if blocked[j]:
            continue
        r = lit_ray[j]
        per_ray_signal[r] += lit_value[j]
        out_spad[k], out_delay[k], out_value[k] = spad[r], lit_len[j] / c_m_s, lit_value[j]
        k += 1
    return out_spad, out_delay, out_value


@njit(**KERNEL)
def start_paths(spad, measure, throughput, filter_transmission, n, q, d, shift):
    """Rays that reach a SPAD: their weight W_0 T / n (0 elsewhere), indices, origins, directions.

    Returns (weight (n,), the landed rays, their pupil points and scene
    directions in float64 and as float32 minus ``shift``).
    """
    weight = np.zeros(spad.shape[0])
    m = 0
    for i in range(spad.shape[0]):
        if spad[i] >= 0:
            weight[i] = measure[i] * throughput[i] * filter_transmission / n
            if weight[i] > 0.0:
                m += 1
    ray = np.empty(m, np.int64)
    o = np.empty((m, 3))
    dd = np.empty((m, 3))
    o32 = np.empty((m, 3), np.float32)
    d32 = np.empty((m, 3), np.float32)
    k = 0
    for i in range(spad.shape[0]):
        if weight[i] > 0.0:
            ray[k] = i
            for c in range(3):
                o[k, c] = q[i, c]
                dd[k, c] = d[i, c]
                o32[k, c] = q[i, c] - shift[c]
                d32[k, c] = d[i, c]
            k += 1
    return weight, ray, o, dd, o32, d32


@njit(**KERNEL)
def landed_sums(spad, signal, background, scale, macro_of_spad, n_macro, n_spad):
    """Sums over the rays that landed (``spad >= 0``) of ``scale`` times their terms.

    Returns per macro-pixel, and for the whole array in a last entry, the sums
    of the signal terms and of their squares (the moments of
    ``estimator._variance_from_moments``), and per SPAD the sum of the
    background terms.
    """
    s1 = np.zeros(n_macro + 1)
    s2 = np.zeros(n_macro + 1)
    bg = np.zeros(n_spad)
    for i in range(spad.shape[0]):
        if spad[i] >= 0:
            y = signal[i] * scale
            m = macro_of_spad[spad[i]]
            s1[m] += y
            s2[m] += y * y
            s1[n_macro] += y
            s2[n_macro] += y * y
            bg[spad[i]] += background[i] * scale
    return s1, s2, bg


@njit(**KERNEL)
def background_bounce(geom, prim, o, d, ray, weight, out, face_offset, f_normal, f_p0, f_parts,
                      offset_m, shift):  # fmt: skip
    """One scene vertex of ``estimator._radiance_factor``'s rays: :func:`backward_bounce`
    without the next event.

    Each hit adds ``weight rho_d / pi`` to ``out`` at its ``ray`` and continues a
    perfect-mirror part (the weight times the mirror reflectance), by the same
    arithmetic as :func:`_shade_one` (the hit recomputed in float64 on the face
    plane, the normal facing the ray). Returns the chain's rays, float64 origins
    and directions, and their float32 forms minus ``shift``.
    """
    m = 0
    for j in range(geom.shape[0]):
        if geom[j] >= 0:
            f = face_offset[geom[j]] + prim[j]
            if _mirror_share(f_parts, f) > 0.0:
                m += 1
    c_ray = np.empty(m, np.int64)
    c_o = np.empty((m, 3))
    c_d = np.empty((m, 3))
    c_o32 = np.empty((m, 3), np.float32)
    c_d32 = np.empty((m, 3), np.float32)
    nc = 0
    for j in range(geom.shape[0]):
        if geom[j] < 0:
            continue
        f = face_offset[geom[j]] + prim[j]
        r = ray[j]
        w = weight[r]
        out[r] += w * f_parts[f, 0] * _INV_PI
        rs = _mirror_share(f_parts, f)
        if rs > 0.0:
            _, x0, x1, x2, n0, n1, n2, m0, m1, m2 = _face_hit(
                f, o[j, 0], o[j, 1], o[j, 2], d[j, 0], d[j, 1], d[j, 2], f_normal, f_p0
            )
            s0, s1, s2 = x0 + offset_m * n0, x1 + offset_m * n1, x2 + offset_m * n2
            weight[r] = w * rs
            c_ray[nc] = r
            c_o[nc, 0], c_o[nc, 1], c_o[nc, 2] = s0, s1, s2
            c_d[nc, 0], c_d[nc, 1], c_d[nc, 2] = m0, m1, m2
            c_o32[nc, 0], c_o32[nc, 1], c_o32[nc, 2] = s0 - shift[0], s1 - shift[1], s2 - shift[2]
            c_d32[nc, 0], c_d32[nc, 1], c_d32[nc, 2] = m0, m1, m2
            nc += 1
    return c_ray, c_o, c_d, c_o32, c_d32


@njit(**KERNEL)
def tree_level(
    level,
    ia,
    ib,
    own,
    ny,
    probe_a,
    probe_b,
    probe_f,
    step,
    tolerance,
    rel_error,
    split,
    indptr,
    spad,
    weight,
    out,
    acc_var,
):
    r"""One level of ``estimator.adaptive_background``'s quadtree.

    (``ia``, ``ib``) are the cells to decide on a grid ``ny`` cells wide, ``own``
    their factors. With ``split``, ``level`` holds the factors of all the
    level's cells, and a cell whose rays land (``indptr`` of the level's
    compressed rows) is a candidate where its factor differs (by more than
    ``tolerance`` times the larger; every such cell if ``tolerance < 0``) from
    one of its 8 neighbours' or from that of a probe in it (probe cells
    ``probe_a``, ``probe_b`` on the finest grid, ``step`` finest cells per
    cell of this level); :math:`\Delta_c` is the largest such difference. A
    candidate is split where, for one of its SPADs, the bound
    :math:`\sigma_i^2 = A_i + \sum_c (w_{ci} \Delta_c)^2 / 4` (each candidate
    taken as holding an edge at the worst place: :math:`p(1-p) \le 1/4`)
    exceeds ``rel_error`` times the SPAD's estimate so far (``out`` plus the
    level's factors times weights; :math:`A_i` = ``acc_var``, the bound of the
    candidates left unsplit at coarser levels). Every cell not split adds its
    factor times its rows' ``weight`` to ``out`` at ``spad`` (a candidate its
    term to ``acc_var``). Returns the split mask.
    """
    n = ia.shape[0]
    nx = level.shape[0]
    delta = np.zeros(n)
    out_split = np.zeros(n, np.bool_)
    if split:
        marked = np.zeros((nx, ny))
        for k in range(probe_a.shape[0]):
            a, b = probe_a[k] // step, probe_b[k] // step
            here, f = level[a, b], probe_f[k]
            diff = abs(f - here)
            if diff > tolerance * max(f, here) and diff > marked[a, b]:
                marked[a, b] = diff
        for k in range(n):
            a, b = ia[k], ib[k]
            c = a * ny + b
            if indptr[c + 1] == indptr[c]:
                continue
            if tolerance < 0.0:
                delta[k] = np.inf
                continue
            dk = marked[a, b]
            for da in range(-1, 2):
                for db in range(-1, 2):
                    x, y = a + da, b + db
                    if (da == 0 and db == 0) or x < 0 or y < 0 or x >= nx or y >= ny:
                        continue
                    other = level[x, y]
                    diff = abs(other - own[k])
                    if diff > tolerance * max(other, own[k]) and diff > dk:
                        dk = diff
            delta[k] = dk
        est = out.copy()
        var = acc_var.copy()
        for k in range(n):
            c = ia[k] * ny + ib[k]
            for e in range(indptr[c], indptr[c + 1]):
                est[spad[e]] += weight[e] * own[k]
                if delta[k] > 0.0:
                    t = weight[e] * delta[k]
                    var[spad[e]] += 0.25 * t * t
        for k in range(n):
            if delta[k] > 0.0:
                c = ia[k] * ny + ib[k]
                for e in range(indptr[c], indptr[c + 1]):
                    bound = rel_error * est[spad[e]]
                    if var[spad[e]] > bound * bound:
                        out_split[k] = True
                        break
    for k in range(n):
        if out_split[k]:
            continue
        c = ia[k] * ny + ib[k]
        for e in range(indptr[c], indptr[c + 1]):
            out[spad[e]] += weight[e] * own[k]
            if delta[k] > 0.0:
                t = weight[e] * delta[k]
                acc_var[spad[e]] += 0.25 * t * t
    return out_split


@njit(**KERNEL)
def probe_cells(uv, factor, half_m, fine_m, step, level, own_ray):
    """Finest-grid cells of ``estimator.adaptive_background``'s probes (sensor ``uv`` [m]).

    Returns their (a, b) cells on the finest grid (clipped to it), and gives
    every cell of ``level`` (``step`` finest cells a side) that holds a probe
    the first such probe's ``factor``, clearing its ``own_ray``.
    """
    n = uv.shape[0]
    nx, ny = level.shape
    pa = np.empty(n, np.int64)
    pb = np.empty(n, np.int64)
    for k in range(n):
        a = int(math.floor((uv[k, 0] + half_m[0]) / fine_m[0]))
        b = int(math.floor((uv[k, 1] + half_m[1]) / fine_m[1]))
        a = min(max(a, 0), nx * step - 1)
        b = min(max(b, 0), ny * step - 1)
        pa[k], pb[k] = a, b
        if own_ray[a // step, b // step]:
            own_ray[a // step, b // step] = False
            level[a // step, b // step] = factor[k]
    return pa, pb
