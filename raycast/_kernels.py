"""numba kernels of raycast: the per-ray math between Embree queries.

Embree finds which mesh each ray meets; everything else a ray does in the
instrument (exact surface intersection, aperture and hole tests, reflection,
the ideal lens, the sequence bookkeeping) runs here, compiled and without the
GIL, so that worker threads overlap. The numpy methods ``interact`` of the
classes in :mod:`raycast.elements` are the readable reference of the same
equations; ``tests/raycast/test_kernels.py`` checks that both agree.

Element parameters are packed one row per element (see ``pack_element``):

- flat mirror (``FLAT``): centre, normal, e1, e2, semi-axes a1, a2
- thin lens (``LENS``): centre, axis, radius, focal length
- holed paraboloid (``OAP``): vertex, local frame (3 x 3, rows), f_p, outer and hole radius
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["FLAT", "LENS", "OAP", "INTERACT", "PASS", "BLOCK", "gather_active", "apply_step",
           "interact_rays"]

FLAT, LENS, OAP = 0, 1, 2
INTERACT, PASS, BLOCK = 0, 1, 2
N_PARAMS = 18


# The helpers index the caller's 2-D arrays (element row g, ray i) instead of
# taking row views: a view per ray costs reference-count atomics that dominate
# the arithmetic. ``out`` holds the exact point (0..2) and new direction (3..5).


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _flat(p, g, o, d, i, out):
    denom = d[i, 0] * p[g, 3] + d[i, 1] * p[g, 4] + d[i, 2] * p[g, 5]
    t = ((p[g, 0] - o[i, 0]) * p[g, 3] + (p[g, 1] - o[i, 1]) * p[g, 4] +
         (p[g, 2] - o[i, 2]) * p[g, 5]) / denom
    for k in range(3):
        out[k] = o[i, k] + t * d[i, k]
        out[3 + k] = d[i, k]
    q0, q1, q2 = out[0] - p[g, 0], out[1] - p[g, 1], out[2] - p[g, 2]
    u = (q0 * p[g, 6] + q1 * p[g, 7] + q2 * p[g, 8]) / p[g, 12]
    v = (q0 * p[g, 9] + q1 * p[g, 10] + q2 * p[g, 11]) / p[g, 13]
    if u * u + v * v > 1.0 or denom >= 0.0:
        return BLOCK
    for k in range(3):
        out[3 + k] = d[i, k] - 2.0 * denom * p[g, 3 + k]
    return INTERACT


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _lens(p, g, o, d, i, out):
    denom = d[i, 0] * p[g, 3] + d[i, 1] * p[g, 4] + d[i, 2] * p[g, 5]
    t = ((p[g, 0] - o[i, 0]) * p[g, 3] + (p[g, 1] - o[i, 1]) * p[g, 4] +
         (p[g, 2] - o[i, 2]) * p[g, 5]) / denom
    r2 = 0.0
    for k in range(3):
        out[k] = o[i, k] + t * d[i, k]
        out[3 + k] = d[i, k]
        r2 += (out[k] - p[g, k]) ** 2
    if r2 > p[g, 6] * p[g, 6]:
        return BLOCK
    scale = p[g, 7] / abs(denom)
    norm = 0.0
    for k in range(3):
        out[3 + k] = p[g, k] + d[i, k] * scale - out[k]
        norm += out[3 + k] ** 2
    norm = math.sqrt(norm)
    for k in range(3):
        out[3 + k] /= norm
    return INTERACT


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _oap(p, g, o, d, i, t_hint, out):
    # local coordinates: entries 3..11 of the row are the local x, y, z axes
    fp = p[g, 12]
    ol0 = ol1 = ol2 = 0.0
    dl0 = dl1 = dl2 = 0.0
    for k in range(3):
        r = o[i, k] - p[g, k]
        ol0 += r * p[g, 3 + k]
        ol1 += r * p[g, 6 + k]
        ol2 += r * p[g, 9 + k]
        dl0 += d[i, k] * p[g, 3 + k]
        dl1 += d[i, k] * p[g, 6 + k]
        dl2 += d[i, k] * p[g, 9 + k]
    a = dl0 * dl0 + dl1 * dl1
    b = 2.0 * (ol0 * dl0 + ol1 * dl1) - 4.0 * fp * dl2
    c = ol0 * ol0 + ol1 * ol1 - 4.0 * fp * ol2
    disc = b * b - 4.0 * a * c
    if disc < 0.0:  # misses the exact surface (grazed the mesh's chords): passes by
        for k in range(3):
            out[k] = o[i, k] + t_hint * d[i, k]
            out[3 + k] = d[i, k]
        return PASS
    q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    t1 = q / a if abs(a) > 1e-15 else math.inf
    t2 = c / q if q != 0.0 else -c / b
    t = t1 if abs(t1 - t_hint) < abs(t2 - t_hint) else t2
    pl0, pl1, pl2 = ol0 + t * dl0, ol1 + t * dl1, ol2 + t * dl2
    for k in range(3):
        out[k] = p[g, k] + pl0 * p[g, 3 + k] + pl1 * p[g, 6 + k] + pl2 * p[g, 9 + k]
        out[3 + k] = d[i, k]
    rho = math.hypot(pl0 - 2.0 * fp, pl1)
    if rho < p[g, 14] or rho > p[g, 13]:
        return PASS
    n0, n1, n2 = -pl0 / (2.0 * fp), -pl1 / (2.0 * fp), 1.0
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
    dn = dl0 * n0 + dl1 * n1 + dl2 * n2
    if dn >= 0.0:
        return BLOCK
    r0, r1, r2 = dl0 - 2 * dn * n0, dl1 - 2 * dn * n1, dl2 - 2 * dn * n2
    for k in range(3):
        out[3 + k] = r0 * p[g, 3 + k] + r1 * p[g, 6 + k] + r2 * p[g, 9 + k]
    return INTERACT


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _interact(etype, p, g, o, d, i, t_hint, out):
    """Ray ``i`` meets element ``g``: the status; ``out`` gets the exact point and new direction."""
    if etype == FLAT:
        return _flat(p, g, o, d, i, out)
    if etype == LENS:
        return _lens(p, g, o, d, i, out)
    return _oap(p, g, o, d, i, t_hint, out)


@njit(cache=True, nogil=True, error_model="numpy")
def interact_rays(etype, params, o, d, t_hint):
    """Vectorised :func:`_interact` of one element (for tests and the reference check)."""
    n = o.shape[0]
    status = np.empty(n, np.int64)
    point = np.empty((n, 3))
    direction = np.empty((n, 3))
    rows = params.reshape(1, -1)
    out = np.empty(6)
    for i in range(n):
        status[i] = _interact(etype, rows, 0, o, d, i, t_hint[i], out)
        point[i] = out[:3]
        direction[i] = out[3:]
    return status, point, direction


@njit(cache=True, nogil=True)
def gather_active(active, o, d, shift):
    """Indices of active rays and their origins (minus ``shift``) and directions as float32."""
    n = 0
    for i in range(active.shape[0]):
        if active[i]:
            n += 1
    idx = np.empty(n, np.int64)
    o32 = np.empty((n, 3), np.float32)
    d32 = np.empty((n, 3), np.float32)
    j = 0
    for i in range(active.shape[0]):
        if active[i]:
            idx[j] = i
            for k in range(3):
                o32[j, k] = o[i, k] - shift[k]
                d32[j, k] = d[i, k]
            j += 1
    return idx, o32, d32


@njit(cache=True, nogil=True, error_model="numpy")
def apply_step(idx, geom, t, o, d, throughput, stage, last, active, alive,
               etypes, params, element_throughput, expected, n_sequence, chord_m, restart_m):
    """Advance every active ray by one Embree hit (see ``Instrument.trace``).

    A miss ends the ray (alive if it met the whole sequence); a re-hit of the
    element just interacted with closer than ``chord_m`` is the mesh's chord
    error and is stepped over; otherwise the element decides: pass (hole,
    beside the aperture), block, or interact, which must be the next element
    of the sequence.
    """
    out = np.empty(6)
    for j in range(idx.shape[0]):
        i = idx[j]
        g = geom[j]
        if g < 0:
            alive[i] = alive[i] and stage[i] == n_sequence
            active[i] = False
            continue
        if g == last[i] and t[j] < chord_m:
            for k in range(3):
                o[i, k] += (t[j] + restart_m) * d[i, k]
            last[i] = -1
            continue
        # explicit dispatch: measured 2x faster than through _interact
        e = etypes[g]
        if e == FLAT:
            status = _flat(params, g, o, d, i, out)
        elif e == LENS:
            status = _lens(params, g, o, d, i, out)
        else:
            status = _oap(params, g, o, d, i, t[j], out)
        ok = status == INTERACT and expected[stage[i]] == g
        if status == BLOCK or (status == INTERACT and not ok):
            alive[i] = False
            active[i] = False
        for k in range(3):
            o[i, k] = out[k] + restart_m * out[3 + k]
            d[i, k] = out[3 + k]
        if ok:
            throughput[i] *= element_throughput[g]
            stage[i] += 1
            last[i] = g
        else:
            last[i] = -1


@njit(cache=True, nogil=True, error_model="numpy")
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
    area = math.pi * radius * radius * 4.0 * half[0] * half[1] * abs(
        inv[0, 0] * inv[1, 1] - inv[0, 1] * inv[1, 0])
    for i in range(n):
        rho = radius * math.sqrt(u[i, 0])
        phi = 2.0 * math.pi * u[i, 1]
        a1, a2 = rho * math.cos(phi), rho * math.sin(phi)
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


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _phong(cos_a, exponent):
    if not math.isfinite(exponent) or cos_a <= 0.0:
        return 0.0
    return (exponent + 2.0) / (2.0 * math.pi) * cos_a**exponent


@njit(cache=True, nogil=True, error_model="numpy")
def shade_hits(geom, prim, o, d, face_offset, f_normal, f_p0, f_parts, beam_o, beam_b,
               beam_axes, beam_par, offset_m):
    """Scene hits of receiver rays: exact point, NEE value before visibility, chains.

    For every hit ray (``geom >= 0``) the hit is recomputed in float64 on the
    face plane; the normal faces the ray. The next-event value is
    f_r(w_beam, w_sensor) F cos(theta_i) for the beam fluence F
    (``raycast.beam``: Gaussian spot or line, packed by ``kernel_params`` as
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
    h = -1
    for j in range(geom.shape[0]):
        if geom[j] < 0:
            continue
        h += 1
        f = face_offset[geom[j]] + prim[j]
        denom = 0.0
        num = 0.0
        for k in range(3):
            denom += d[j, k] * f_normal[f, k]
            num += (f_p0[f, k] - o[j, k]) * f_normal[f, k]
        t = num / denom
        sign = -1.0 if denom > 0.0 else 1.0
        pos[h] = j
        seg[h] = t
        to0 = to1 = to2 = 0.0
        for k in range(3):
            x[h, k] = o[j, k] + t * d[j, k]
            nrm[h, k] = sign * f_normal[f, k]
        to0, to1, to2 = beam_o[0] - x[h, 0], beam_o[1] - x[h, 1], beam_o[2] - x[h, 2]
        r = math.sqrt(to0 * to0 + to1 * to1 + to2 * to2)
        dist[h] = r
        w_in[h, 0], w_in[h, 1], w_in[h, 2] = to0 / r, to1 / r, to2 / r
        cos_i = cos_o = 0.0
        for k in range(3):
            cos_i += nrm[h, k] * w_in[h, k]
            cos_o -= nrm[h, k] * d[j, k]
            sh_o[h, k] = x[h, k] + offset_m * nrm[h, k]
        rd, rs, gl, rr = f_parts[f, 0], f_parts[f, 1], f_parts[f, 2], f_parts[f, 3]
        diffuse[h] = rd
        mirror[h] = rs if (rs > 0.0 and not math.isfinite(gl)) else 0.0
        dn = 0.0
        for k in range(3):
            dn += d[j, k] * nrm[h, k]
        for k in range(3):
            new_d[h, k] = d[j, k] - 2.0 * dn * nrm[h, k]
        if cos_i <= 0.0 or cos_o <= 0.0:
            value[h] = 0.0
            continue
        cos_s = cos_r = 0.0
        for k in range(3):
            cos_s -= (2.0 * cos_i * nrm[h, k] - w_in[h, k]) * d[j, k]
            cos_r -= w_in[h, k] * d[j, k]
        brdf = rd / math.pi + rs * _phong(cos_s, gl) + rr * _phong(cos_r, gl)
        # axial distance of x from the emitter, then the fluence of the beam kind
        z = -(to0 * beam_b[0] + to1 * beam_b[1] + to2 * beam_b[2])
        if z <= 0.0:
            value[h] = 0.0
            continue
        # perpendicular distance from the axis, without the cancellation of r^2 - z^2
        r2 = ((-to0 - z * beam_b[0]) ** 2 + (-to1 - z * beam_b[1]) ** 2 +
              (-to2 - z * beam_b[2]) ** 2)
        waist_m, divergence_rad = beam_par[1], beam_par[2]
        w2 = waist_m * waist_m + (divergence_rad * z) ** 2
        if beam_par[0] == 0.0:  # Gaussian spot (raycast.beam.GaussianBeam.fluence)
            value[h] = brdf * 2.0 / (math.pi * w2) * math.exp(-2.0 * r2 / w2) * cos_i
            continue
        # line laser (raycast.beam.LineBeam.fluence): Gaussian across, top-hat along
        u = -(to0 * beam_axes[0, 0] + to1 * beam_axes[0, 1] + to2 * beam_axes[0, 2])
        v = -(to0 * beam_axes[1, 0] + to1 * beam_axes[1, 1] + to2 * beam_axes[1, 2])
        fan_tan = beam_par[3]
        if abs(v) > z * fan_tan:
            value[h] = 0.0
            continue
        f_z = math.sqrt(2.0 / (math.pi * w2)) * math.exp(-2.0 * u * u / w2) / (2.0 * z * fan_tan)
        value[h] = brdf * f_z * (r / z) * cos_i
    return pos, seg, x, nrm, value, sh_o, w_in, dist, diffuse, mirror, new_d
