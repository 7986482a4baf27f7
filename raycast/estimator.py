r"""The bidirectional estimator of the optical response (docs/architecture.md, Baseline physics).

**Receiver paths** are parameterised where the scene radiance is defined, on
the entrance pupil: a point uniform on a disc that holds the clear aperture
and a direction uniform in sensor coordinates over the array, mapped to the
scene by the measured image Jacobian :math:`J`. Each ray stands for the
measure (area x projected solid angle)

.. math::

    W_0 = \pi r_p^2 \, A_{uv} \, |\det J^{-1}| \, / \, (1 + |t|^2)^2 ,

with :math:`t` the direction's tangent offsets, and the energy on a SPAD is
:math:`\langle W_0 T L \, 1[\text{lands on it}] \rangle`: each ray is traced
through galvos, OAP (exact paraboloid) and lens
(:class:`~raycast.instrument.Instrument`) to find the SPAD it lands on and the
receive-path efficiency :math:`T`. Power is conserved along rays, so this holds
even though the ideal thin lens (an f tan(theta) mapping) does not conserve
etendue at f/1, which sampling on the SPAD would assume. At every scene hit
**next-event estimation** connects to the laser beam: with fluence :math:`F`
of the beam at the hit (:mod:`raycast.beam`: Gaussian spot, line or flash), a shadow
ray towards the exit pupil for visibility and the BRDF :math:`f_r`,

.. math::

    L = f_r(\omega_\text{beam}, \omega_\text{sensor}) \, F \cos\theta_i .

The per-ray arithmetic runs in :mod:`raycast._kernels` (numba, no GIL), whose
numpy references are :func:`raycast.brdf.evaluate_brdf` and
:meth:`raycast.beam.GaussianBeam.fluence`.

Perfect-mirror parts continue the backward path (specular chains, up to
``max_bounces``). The same rays give the **background coupling**: the
radiance of a diffuse surface under ambient irradiance :math:`E` is
:math:`\rho_d E / \pi` (the paper's convention), so the coupling is
:math:`\langle W_0 T \rho_d / \pi \, 1[\text{lands}] \rangle` [m^2]. With a
few receiver rays per SPAD (a line column) each SPAD's coupling comes from a
quadrature of its own instead (:func:`adaptive_background`).

**Forward paths** carry what the backward ones cannot: a beam that reaches the
receiver by perfect mirrors only has a delta-like phase-space density that a
backward ray almost never meets. Beam rays (Gaussian in position and angle)
follow their specular chains back into the instrument and onto the sensor. The
two path classes are disjoint (at least one non-delta vertex, or none), so the
estimates add. Paths with two or more diffuse vertices are neglected.

**Delays** are round-trip path lengths over c from the exit pupil's reference
plane (perpendicular to the beam through its centre) and back to it, which is
what a range-calibrated instrument measures; internal paths are equal for all
rays by Fermat's principle and drop out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from raycast import _kernels
from raycast._embree import counting_rays, current_tally, executor, serial_queries
from raycast.beam import FlashBeam, GaussianBeam, LineBeam
from raycast.brdf import reflect
from raycast.geometry import Pose
from raycast.instrument import Instrument
from raycast.response import OpticalResponse, Truth
from raycast.scene import Scene
from raycast.sensor import SensorLayout
from spadbase.constants import C_M_S

__all__ = [
    "trace_position",
    "centre_rays",
    "Tally",
    "background_geometry",
    "background_ratio",
    "BackgroundQuadrature",
    "background_quadrature",
    "adaptive_background",
    "full_background",
]

Beam = GaussianBeam | LineBeam | FlashBeam

# Shadow and continuation rays start this far off the surface [m], or in a large scene
# this many float32 epsilons of its half-extent (_surface_offset_m), whichever is larger.
_SURFACE_OFFSET_M = 1e-6
_OFFSET_EPSILONS = 4.0
# Receiver rays per chunk of work (fixed, so results do not depend on threads).
_CHUNK_RAYS = 16_384
# Receiver rays enter the instrument from this far in front of the pupil [m].
_APPROACH_M = 1.0
# Directions are sampled over the array widened on each side by the measured
# blur of the receiver (Instrument.image_blur_m: aberrations and defocus) times
# this factor (a 41 x 41 pupil grid under-samples the rim, where the blur is
# largest), and by at least this many pitches, so that light landing on the
# array from just outside its nominal field is sampled.
_BLUR_FACTOR = 1.2
_SENSOR_MARGIN_SPADS = 0.25
# background_geometry: receiver rays per SPAD of the array (a stratified quadrature,
# per-SPAD error ~1.3 % rms on the automotive array) and the fixed seed of its jitter
_GEOMETRY_RAYS_PER_SPAD = 336
_GEOMETRY_SEED = 20261218
# adaptive_background: the quadtree's depth (cells of pitch / 2**levels at the finest,
# 256 rays per SPAD where an edge crosses it) and the fixed seed of its quadrature's scramble
_BACKGROUND_LEVELS = 4
_BACKGROUND_SEED = 20261219
# two cells "differ" (adaptive_background) where their radiance factors differ by more
# than this fraction of the larger: equal materials give equal factors to ~1e-16
_BACKGROUND_TOLERANCE = 1e-9
# adaptive_background refines a SPAD's differing cells while the bound on its error
# (sigma_i, the cells' factor jumps taken as edges at the worst place) exceeds this
# fraction of its coupling: 3 sigma within 5 %
_BACKGROUND_REL_ERROR = 0.015


@dataclass
class Tally:
    """Running sums of one position's estimate (internal, mutable)."""

    n_spad: int
    spad: list[np.ndarray]
    delay: list[np.ndarray]
    energy: list[np.ndarray]

    @classmethod
    def empty(cls, n_spad: int) -> Tally:
        return cls(n_spad, [], [], [])

    def add(self, spad: np.ndarray, delay_s: np.ndarray, energy: np.ndarray) -> None:
        keep = energy > 0
        self.spad.append(spad[keep].astype(np.int32))
        self.delay.append(delay_s[keep])
        self.energy.append(energy[keep])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.spad:
            return np.zeros(0, np.int32), np.zeros(0), np.zeros(0)
        return np.concatenate(self.spad), np.concatenate(self.delay), np.concatenate(self.energy)


def _surface_offset_m(scene: Scene) -> float:
    r"""How far off a surface shadow and continuation rays start in ``scene`` [m].

    Embree takes float32 coordinates relative to the scene's centre
    (:class:`raycast._embree.EmbreeScene`), so a point at local coordinate
    :math:`|x| \le R` (``half_extent_m``) is rounded by up to half an ulp,
    :math:`\epsilon R / 2` per axis with :math:`\epsilon = 2^{-23}`, and so are the
    triangle's vertices: the start of a ray lies within :math:`\sqrt 3\,\epsilon R`
    of where it was put, relative to the rounded plane. An offset smaller than that
    lets the ray start behind its own face and hit it again at
    :math:`t \approx 0` (a shadow ray then finds the surface unlit, a mirror's
    reflection sees the mirror). The offset is therefore scaled with the scene's
    extent, as error bounds on ray origins prescribe (M. Pharr, W. Jakob and
    G. Humphreys, *Physically Based Rendering*, 3rd ed., Morgan Kaufmann 2016,
    sec. 3.9; C. Waechter and N. Binder, "A fast and robust method for avoiding
    self-intersection", *Ray Tracing Gems*, Apress 2019, ch. 6):
    :math:`\max(10^{-6}\,\text{m},\ 4 \epsilon R)`, about 2.3 times the bound.
    At the street's :math:`R \approx 97` m that is 46 um, where 1 um let ~47 % of the
    rays from the end wall back towards the sensor hit the wall again.

    Examples
    --------
    >>> import trimesh
    >>> from raycast.brdf import lambertian
    >>> from raycast.scene import Scene, SceneObject
    >>> box = SceneObject("b", trimesh.creation.box((200.0, 1.0, 1.0)), lambertian(0.5))
    >>> round(_surface_offset_m(Scene((box,))) / (4 * 2.0**-23 * 100.0), 12)
    1.0
    """
    eps = float(np.finfo(np.float32).eps)
    return max(_SURFACE_OFFSET_M, _OFFSET_EPSILONS * eps * scene.embree.half_extent_m)


def _pupil_start(o: np.ndarray, d: np.ndarray, instrument: Instrument) -> np.ndarray:
    """Signed path length from the pupil reference plane to ``o`` along ``d`` [m]."""
    b = instrument.beam
    return ((o - b.origin) @ b.direction) / (d @ b.direction)


@dataclass(frozen=True, eq=False)
class _PupilSampling:
    """What :func:`_kernels.pupil_rays` needs, computed once per position."""

    centre: np.ndarray
    radius_m: float
    e1: np.ndarray
    e2: np.ndarray
    axis: np.ndarray
    uv0: np.ndarray
    inv_jacobian: np.ndarray
    half_m: np.ndarray

    @classmethod
    def of(cls, instrument: Instrument) -> _PupilSampling:
        """The sampling of ``instrument`` (cached on it: it depends on the instrument only)."""
        cached = instrument.__dict__.get("_pupil_sampling")
        if cached is not None:
            return cached
        sampling = cls._of(instrument)
        instrument.__dict__["_pupil_sampling"] = sampling
        return sampling

    @classmethod
    def _of(cls, instrument: Instrument) -> _PupilSampling:
        layout = instrument.layout
        centre, radius = instrument.pupil
        e1, e2 = instrument.beam.transverse_axes()
        uv0, jac = instrument.image_jacobian
        margin = max(_SENSOR_MARGIN_SPADS * layout.pitch_m, _BLUR_FACTOR * instrument.image_blur_m)
        half = 0.5 * np.array([layout.n_cols, layout.n_rows]) * layout.pitch_m + margin
        return cls(centre, radius, e1, e2, instrument.beam.direction, uv0, np.linalg.inv(jac), half)


def _sample_pupil_rays(
    sampling: _PupilSampling, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Receiver rays parameterised on the entrance pupil (module docstring: W_0).

    Returns the pupil points, the instrument entry points, unit scene
    directions (all (n, 3)), the measure of each ray (n,) [m^2 sr] and its
    sensor position (n, 2) [m] (x along the array's columns, from its centre).
    """
    s = sampling
    u = rng.random((n, 4))
    q, start, d, measure = _kernels.pupil_rays(
        u,
        s.centre,
        s.radius_m,
        s.e1,
        s.e2,
        s.axis,
        s.uv0,
        s.inv_jacobian,
        s.half_m,
        _APPROACH_M,
    )
    return q, start, d, measure, (2.0 * u[:, 2:] - 1.0) * s.half_m


def _backward(
    scene: Scene,
    instrument: Instrument,
    n: int,
    max_bounces: int,
    rng: np.random.Generator,
    tally: Tally,
    beam_args: tuple,
    pose: Pose | None,
    sampling: _PupilSampling,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Receiver paths with next-event estimation.

    ``beam_args`` are the illumination's ``kernel_params`` in the scene frame;
    ``pose`` places the instrument (whose frame the pupil rays are sampled in)
    in the scene. Returns the SPAD each ray lands on (-1 if none) and its
    signal and background-coupling contributions (already divided by ``n``),
    its geometric weight :math:`W_0 T / n` (0 where it did not land) and its
    sensor position (n, 2) [m].
    The per-vertex arithmetic is :func:`raycast._kernels.backward_bounce`.
    """
    q, start, d, measure, uv = _sample_pupil_rays(sampling, n, rng)
    spad, res = instrument.land(start, -d)
    embree = scene.embree
    shift = embree.origin_m
    weight, ray, o, d, o32, d32 = _kernels.start_paths(
        spad, measure, res.throughput, instrument.filter_transmission, n, q, d, shift
    )
    geometric = weight.copy()  # backward_bounce scales ``weight`` along mirror chains
    if pose is not None:
        o, d = pose.points(o), pose.directions(d)
        o32 = np.ascontiguousarray(o - shift, dtype=np.float32)
        d32 = np.ascontiguousarray(d, dtype=np.float32)
    per_ray_signal = np.zeros(n)
    per_ray_bg = np.zeros(n)
    path = np.zeros(ray.size)  # from the pupil plane, where q lies
    faces = scene.packed_faces
    for _ in range(max_bounces):
        if ray.size == 0:
            break
        geom, prim, _t = embree.intersect_local(o32, d32)
        (sh_o32, sh_d32, sh_t32, lit_ray, lit_value, lit_len, ray, path, o, d, o32, d32) = (
            _kernels.backward_bounce(
                geom,
                prim,
                o,
                d,
                ray,
                path,
                weight,
                per_ray_bg,
                *faces,
                *beam_args,
                _surface_offset_m(scene),
                shift,
            )
        )
        if lit_ray.size:
            blocked = embree.occluded_local(sh_o32, sh_d32, sh_t32)
            tally.add(
                *_kernels.add_visible(
                    blocked, lit_ray, lit_value, lit_len, spad, per_ray_signal, C_M_S
                )
            )
    return spad, per_ray_signal, per_ray_bg, geometric, uv


def background_geometry(instrument: Instrument) -> np.ndarray:
    r"""Each SPAD's share of the receiver's etendue [m^2 sr].

    :math:`G_i = \langle W_0 T\, 1[\text{lands on } i]\rangle`: the background
    coupling of SPAD ``i`` per unit of the scene's radiance factor
    :math:`\rho_d / \pi`.

    The camera equation of the whole receive path (pupil, galvos, OAP, lens,
    filter: vignetting, :math:`\cos^4` falloff and the image Jacobian included)
    per SPAD, by the estimator's own receiver rays with their directions on a
    jittered grid over the array's image (:math:`k_x \times k_y` strata with
    the array's aspect, one ray each, ~336 per SPAD) and the pupil points on a
    permuted grid. Stratification removes the landing noise of plain sampling
    (its per-SPAD error falls as :math:`n^{-3/4}` instead of :math:`n^{-1/2}`):
    ~1.3 % rms per SPAD on the automotive array, for 0.15 s once per
    instrument. The jitter comes from a fixed seed: a quadrature of the
    instrument, the same in every run and for every scan seed. Cached on the
    instrument (it does not depend on the pose or the scene).
    """
    cached = instrument.__dict__.get("_background_geometry")
    if cached is not None:
        return cached
    layout = instrument.layout
    s = _PupilSampling.of(instrument)
    n_want = _GEOMETRY_RAYS_PER_SPAD * layout.n_spad
    kx = max(1, round(float(np.sqrt(n_want * s.half_m[0] / s.half_m[1]))))
    ky = max(1, n_want // kx)
    n = kx * ky
    rng = np.random.default_rng(_GEOMETRY_SEED)
    k = max(1, int(np.sqrt(n)))
    geometry = np.zeros(layout.n_spad)
    rows_per_chunk = max(1, _CHUNK_RAYS * 4 // ky)
    for i0 in range(0, kx, rows_per_chunk):
        i1 = min(kx, i0 + rows_per_chunk)
        m = (i1 - i0) * ky
        u = rng.random((m, 4))
        gi, gj = np.divmod(np.arange(m), ky)
        u[:, 2] = (i0 + gi + u[:, 2]) / kx
        u[:, 3] = (gj + u[:, 3]) / ky
        pupil = rng.permutation(m) % (k * k)
        u[:, 0] = (pupil // k + u[:, 0]) / k
        u[:, 1] = (pupil % k + u[:, 1]) / k
        _q, start, d, measure = _kernels.pupil_rays(
            u, s.centre, s.radius_m, s.e1, s.e2, s.axis, s.uv0, s.inv_jacobian, s.half_m,
            _APPROACH_M,
        )  # fmt: skip
        spad, res = instrument.land(start, -d)
        landed = spad >= 0
        w = measure[landed] * res.throughput[landed] * (instrument.filter_transmission / n)
        geometry += np.bincount(spad[landed], w, minlength=layout.n_spad)
    geometry.flags.writeable = False
    instrument.__dict__["_background_geometry"] = geometry
    return geometry


def background_ratio(
    background: np.ndarray, weight: np.ndarray, geometry: np.ndarray, layout: SensorLayout
) -> np.ndarray:
    r"""Per-SPAD background coupling from the traced rays and the receiver's geometry [m^2].

    The coupling of SPAD :math:`i` is :math:`G_i \bar\rho_i` with
    :math:`G_i` its geometric share (:func:`background_geometry`) and
    :math:`\bar\rho_i = \sum_r b_r / \sum_r w_r` over the rays that landed on
    it (:math:`b_r = w_r \rho_{d,r} / \pi`, the plain estimator's terms, and
    :math:`w_r = W_0 T / n` their geometric weights): the ratio estimator
    (W. G. Cochran, *Sampling Techniques*, 3rd ed., Wiley 1977, ch. 6) with
    the geometry, which the plain estimator :math:`\sum_r b_r` samples
    with ~5 rays per SPAD (47 % spread), known from the quadrature. Where the
    SPAD sees one surface :math:`\bar\rho_i` is exact whatever the number of
    rays; the noise left is that of the scene's reflectance across the SPAD's
    footprint. A SPAD no ray landed on takes its macro-pixel's
    :math:`\bar\rho` (else the array's).

    Examples
    --------
    >>> from raycast.sensor import SensorLayout
    >>> lay = SensorLayout(n_rows=2, n_cols=2, pitch_m=1e-5, macro_size=2)
    >>> background_ratio(np.array([0.2, 0.0, 0.1, 0.3]), np.array([2.0, 0.0, 1.0, 3.0]),
    ...                  np.full(4, 10.0), lay).round(6).tolist()
    [1.0, 1.0, 1.0, 1.0]
    """
    b = np.asarray(background, np.float64)
    w = np.asarray(weight, np.float64)
    macro = np.asarray(layout.macro_of_spad)
    b_m = np.bincount(macro, b, minlength=layout.n_macro)
    w_m = np.bincount(macro, w, minlength=layout.n_macro)
    array_rho = b.sum() / w.sum() if w.sum() > 0.0 else 0.0
    rho_m = np.divide(b_m, w_m, out=np.full(layout.n_macro, array_rho), where=w_m > 0.0)
    rho = np.divide(b, w, out=rho_m[macro].copy(), where=w > 0.0)
    return geometry * rho


@dataclass(frozen=True, eq=False)
class BackgroundQuadrature:
    r"""A fixed stratified set of receiver rays aligned to the SPAD grid (instrument frame).

    The array's image (plus a margin of whole pitches covering
    :data:`_PupilSampling`'s blur margin) is cut into cells of
    ``pitch / 2**levels``, one direction each, so that every SPAD's
    boundary is a cell boundary: in each pitch cell the directions are an
    Owen-scrambled (0, 2 levels, 2)-net (:func:`_scrambled_net`), one point in
    every finest cell and in every other elementary box of its area; the pupil
    points are a permuted jittered grid.
    ``q`` and ``d`` are (kx, ky, 3) pupil points and scene directions over the
    cell grid (x along the array's columns), ``spad`` and ``weight`` the SPAD
    each ray lands on (-1 if none) and its measure :math:`W_0 T / n` [m^2 sr]
    (0 if lost), flattened in the same order. ``pitch_cells`` = 2**levels;
    ``half_m`` the half-size of the gridded image (sensor x, y) [m]. ``cells``
    holds, for each level (0: cells of one pitch, ``levels``: the finest), the
    weight its cells' rays bring to each SPAD, as (indptr, spad, weight) over
    the level's cells in row-major order (compressed sparse rows). ``rep`` holds,
    for each level, the finest cell (a, b) whose ray stands for each of its cells
    in :func:`adaptive_background` (:func:`_representatives`).
    """

    q: np.ndarray
    d: np.ndarray
    spad: np.ndarray
    weight: np.ndarray
    pitch_cells: int
    half_m: np.ndarray
    n_spad: int
    cells: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    rep: tuple[tuple[np.ndarray, np.ndarray], ...]

    @cached_property
    def rep_lookup(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """Per level: each cell's representative as a flat index into the rays, and
        whether it is its parent's (False at level 0)."""
        ky = self.q.shape[1]
        out = []
        for lv, (a, b) in enumerate(self.rep):
            if lv == 0:
                kept = np.zeros(a.shape, bool)
            else:
                pa, pb = (np.repeat(np.repeat(x, 2, 0), 2, 1) for x in self.rep[lv - 1])
                kept = (a == pa) & (b == pb)
            out.append((a * ky + b, kept))
        return tuple(out)

    @property
    def geometry(self) -> np.ndarray:
        """Each SPAD's share of the receiver's etendue by this quadrature [m^2 sr]."""
        landed = self.spad >= 0
        return np.bincount(self.spad[landed], self.weight[landed], minlength=self.n_spad)


def _cell_sums(
    spad: np.ndarray, weight: np.ndarray, kx: int, ky: int, step: int, n_spad: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(indptr, spad, weight) of the cells of ``step`` x ``step`` quadrature cells (CSR)."""
    landed = np.flatnonzero(spad >= 0)
    gi, gj = np.divmod(landed, ky)
    ny = ky // step
    cell = (gi // step) * ny + gj // step
    key, inverse = np.unique(cell * n_spad + spad[landed], return_inverse=True)
    sums = np.bincount(inverse, weight[landed], minlength=key.size)
    cells = key // n_spad
    indptr = np.searchsorted(cells, np.arange((kx // step) * ny + 1))
    return indptr, (key % n_spad).astype(np.int64), sums


def _scrambled_net(m: int, n_sets: int, rng: np.random.Generator) -> np.ndarray:
    r"""``n_sets`` independent Owen-scrambled (0, m, 2)-nets in base 2 of :math:`2^m` points each.

    The Hammersley set :math:`(i / 2^m, \phi_2(i))`, :math:`\phi_2` the
    radical inverse in base 2, is a (0, m, 2)-net: every elementary box
    :math:`[a 2^{-j}, (a+1) 2^{-j}) \times [b 2^{-(m-j)}, (b+1) 2^{-(m-j)})`
    holds exactly one point (H. Niederreiter, *Random Number Generation and
    Quasi-Monte Carlo Methods*, SIAM 1992, ch. 4). Each coordinate is
    scrambled by a random permutation tree of its digits, the digit after the
    prefix :math:`d_1..d_{k-1}` flipped by a random bit of that prefix, and
    the digits past the m-th are uniform (A. B. Owen, "Randomly permuted
    (t,m,s)-nets and (t,s)-sequences", Springer LNS 106, 299, 1995): every
    point is then uniform on the square and the net property is kept. Its
    variance is at most twice a plain sample's for any square-integrable
    integrand (:math:`(b/(b-1))^{s-1}`, A. B. Owen, "Monte Carlo variance of
    scrambled net quadrature", SIAM J. Numer. Anal. 34, 1884, 1997), and for
    the indicator of a region with a smooth edge it falls at least as
    :math:`n^{-4/3}` (Z. He and X. Wang, SIAM J. Numer. Anal. 53, 2488,
    2015) where a plain sample's falls as :math:`n^{-1}`; measured on a
    straight edge, :math:`n^{-3/2}` as for a jittered grid
    (``tests/raycast/test_adaptive_background.py``). Returns
    (n_sets, 2**m, 2) in [0, 1).

    Examples
    --------
    >>> pts = _scrambled_net(4, 1, np.random.default_rng(0))[0]
    >>> sorted(np.floor(pts[:, 0] * 4) * 4 + np.floor(pts[:, 1] * 4)) == list(range(16))
    True
    """
    n = 1 << m
    i = np.arange(n, dtype=np.int64)
    rev = np.zeros(n, np.int64)
    for k in range(m):
        rev |= ((i >> k) & 1) << (m - 1 - k)
    digits = np.empty((n_sets, n, 2), np.int64)
    for c, x in enumerate((i, rev)):
        out = np.broadcast_to(x, (n_sets, n)).copy()
        for k in range(m):
            prefix = x >> (m - k)  # the first k digits (k = 0: the empty prefix)
            flips = rng.integers(0, 2, size=(n_sets, 1 << k), dtype=np.int64)
            out ^= flips[:, prefix] << (m - 1 - k)
        digits[:, :, c] = out
    return (digits + rng.random((n_sets, n, 2))) / n


def _representatives(
    levels: int, px: int, py: int, rng: np.random.Generator
) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    r"""Per level, the finest cell whose ray stands for each cell of a quadtree over
    ``px`` x ``py`` pitch cells of :math:`2^{levels}` finest cells a side.

    The finest cells of a pitch cell are ranked by a digitally shifted Sobol
    (0, 2)-sequence in base 2 (the van der Corput sequence and the second Sobol
    coordinate, whose generator matrix is Pascal's triangle mod 2: I. M. Sobol',
    USSR Comput. Math. Math. Phys. 7, 86, 1967; Niederreiter 1992, ch. 4), each
    coordinate's digits XOR-ed with random bits per pitch cell; a cell's
    representative is its finest cell of lowest rank. The first :math:`4^k` points of
    a (0, 2)-sequence are a (0, 2k, 2)-net, and a digital shift keeps that, so each
    of a cell's four children holds one of the ranks up to its parent's next four:
    the child that holds the parent's representative keeps it (its ray is traced
    once), and a pitch cell's representative is uniform over it. The quadtree's
    coarse rays are then jittered over each cell, not all in its corner: a feature
    thinner than a pitch that runs along a row or a column of the array, between
    rays one pitch apart, is no longer missed in every cell it crosses.

    Examples
    --------
    >>> rep = _representatives(2, 1, 1, np.random.default_rng(0))
    >>> [r[0].shape for r in rep]  # one pitch cell: 1, 2 x 2 and 4 x 4 cells
    [(1, 1), (2, 2), (4, 4)]
    >>> a0, b0 = int(rep[0][0][0, 0]), int(rep[0][1][0, 0])
    >>> bool(rep[1][0][a0 // 2, b0 // 2] == a0 and rep[1][1][a0 // 2, b0 // 2] == b0)
    True
    """
    r = 1 << levels
    m = 2 * levels
    i = np.arange(1 << m)
    digits = (i[:, None] >> np.arange(m)) & 1  # a_k of i = sum a_k 2^k
    pascal = np.array([[math.comb(k, j) % 2 for k in range(m)] for j in range(m)])
    weights = 1 << (levels - 1 - np.arange(levels))
    # the first ``levels`` digits of x (the radical inverse) and y: the point's finest cell
    u = digits[:, :levels] @ weights
    v = ((digits @ pascal.T) % 2)[:, :levels] @ weights
    shift = rng.integers(0, r, size=(2, px, py))
    ranks = np.empty((px, r, py, r), np.int64)
    ca, cb = np.indices((px, py))
    for k in range(1 << m):
        ranks[ca, u[k] ^ shift[0], cb, v[k] ^ shift[1]] = k
    out = []
    for lv in range(levels + 1):
        s = r >> lv
        nx, ny = px * r // s, py * r // s
        block = ranks.reshape(nx, s, ny, s).transpose(0, 2, 1, 3).reshape(nx, ny, s * s)
        k = np.argmin(block, axis=2)
        a = np.arange(nx)[:, None] * s + k // s
        b = np.arange(ny)[None, :] * s + k % s
        for x in (a, b):
            x.flags.writeable = False
        out.append((a, b))
    return tuple(out)


def background_quadrature(
    instrument: Instrument, levels: int = _BACKGROUND_LEVELS, seed: int = _BACKGROUND_SEED
) -> BackgroundQuadrature:
    """The instrument's :class:`BackgroundQuadrature` with cells of ``pitch / 2**levels``.

    Traced through the instrument once (``Instrument.land``: galvos, OAP,
    lens, vignetting) and cached on it per ``levels`` and ``seed``: it depends
    on neither the pose nor the scene. The scramble comes from a fixed seed (a
    quadrature of the instrument, the same in every run and for every scan
    seed); another ``seed`` gives an independent one (a reference's own error).
    """
    key = f"_background_quadrature_{levels}_{seed}"
    cached = instrument.__dict__.get(key)
    if cached is not None:
        return cached
    layout = instrument.layout
    s = _PupilSampling.of(instrument)
    pitch = layout.pitch_m
    r = 2**levels
    array_half = 0.5 * np.array([layout.n_cols, layout.n_rows]) * pitch
    margin_pitches = np.ceil((s.half_m - array_half) / pitch - 1e-9).astype(int)
    half = array_half + margin_pitches * pitch
    px, py = np.rint(2.0 * half / pitch).astype(int).tolist()
    kx, ky = px * r, py * r
    n = kx * ky
    rng = np.random.default_rng(seed)
    # directions: one scrambled net per pitch cell, its point in fine cell (fx, fy)
    net = _scrambled_net(2 * levels, px * py, rng)
    cell = np.arange(px * py)[:, None]
    ca, cb = cell // py, cell % py
    fine = (ca * r + np.floor(net[..., 0] * r).astype(np.int64)) * ky + (
        cb * r + np.floor(net[..., 1] * r).astype(np.int64)
    )
    u = np.empty((n, 4))
    u[fine.ravel(), 2] = ((ca + net[..., 0]) / px).ravel()
    u[fine.ravel(), 3] = ((cb + net[..., 1]) / py).ravel()
    k = max(1, int(np.sqrt(n)))
    pupil = rng.permutation(n) % (k * k)
    u[:, 0] = (pupil // k + rng.random(n)) / k
    u[:, 1] = (pupil % k + rng.random(n)) / k
    spad = np.full(n, -1, np.int64)
    weight = np.zeros(n)
    q = np.empty((n, 3))
    d = np.empty((n, 3))
    for i0 in range(0, n, 4 * _CHUNK_RAYS):
        sl = slice(i0, min(n, i0 + 4 * _CHUNK_RAYS))
        q[sl], start, d[sl], measure = _kernels.pupil_rays(
            u[sl], s.centre, s.radius_m, s.e1, s.e2, s.axis, s.uv0, s.inv_jacobian, half,
            _APPROACH_M,
        )  # fmt: skip
        landed_spad, res = instrument.land(start, -d[sl])
        landed = landed_spad >= 0
        spad[sl] = landed_spad
        weight[sl] = np.where(
            landed, measure * res.throughput * (instrument.filter_transmission / n), 0.0
        )
    spad[weight <= 0.0] = -1
    for a in (q, d, spad, weight):
        a.flags.writeable = False
    n_spad = layout.n_spad
    cells = tuple(_cell_sums(spad, weight, kx, ky, r >> lv, n_spad) for lv in range(levels + 1))
    # the representatives' digital shifts come from a generator of their own, so that
    # the quadrature's rays are those of the same seed before they were added
    rep = _representatives(levels, px, py, np.random.default_rng([seed, 1]))
    quadrature = BackgroundQuadrature(
        q.reshape(kx, ky, 3), d.reshape(kx, ky, 3), spad, weight, r, half, n_spad, cells, rep
    )
    instrument.__dict__[key] = quadrature
    return quadrature


def _radiance_factor(
    scene: Scene,
    q: np.ndarray,
    d: np.ndarray,
    pose: Pose | None,
    max_bounces: int,
    beam_args: tuple,
) -> np.ndarray:
    r"""Per receiver ray (instrument frame): :math:`\sum_k \rho_{d,k} / \pi \prod_{j<k} \rho_{s,j}`.

    The background's radiance factor along the ray and its perfect-mirror
    chain (the plain estimator's per-ray term for unit weight), by
    :func:`raycast._kernels.background_bounce`: the receiver paths' kernel
    (:func:`raycast._kernels.backward_bounce`) without the next event, the
    same arithmetic (``tests/raycast/test_adaptive_background.py`` compares
    them). ``beam_args`` is not used (kept for the callers' symmetry).
    """
    return _radiance_walk(scene, q, d, pose, max_bounces)


def _radiance_walk(
    scene: Scene,
    q: np.ndarray,
    d: np.ndarray,
    pose: Pose | None,
    max_bounces: int,
    on_hit: Callable[[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]
    | None = None,
) -> np.ndarray:
    """:func:`_radiance_factor`'s walk of the rays (q, d) (instrument frame) and their
    perfect-mirror chains, by :func:`raycast._kernels.background_bounce`.

    ``on_hit(bounce, ray, geom, prim, t, d)``, if given, sees each bounce's
    intersections before the kernel moves the rays on: ``ray`` the indices of the
    rays still traced, ``geom``/``prim``/``t`` Embree's answer for them, ``d`` their
    directions (scene frame); ``raycast.coverage`` records the faces met that way.
    """
    n = len(q)
    out = np.zeros(n)
    if n == 0:
        return out
    if pose is not None:
        q, d = pose.points(q), pose.directions(d)
    embree = scene.embree
    shift = embree.origin_m
    faces = scene.packed_faces
    offset = _surface_offset_m(scene)
    o = np.ascontiguousarray(q, dtype=np.float64)
    d = np.ascontiguousarray(d, dtype=np.float64)
    o32 = np.ascontiguousarray(o - shift, dtype=np.float32)
    d32 = np.ascontiguousarray(d, dtype=np.float32)
    ray = np.arange(n, dtype=np.int64)
    weight = np.ones(n)
    for bounce in range(max_bounces):
        if ray.size == 0:
            break
        geom, prim, t = embree.intersect_local(o32, d32)
        if on_hit is not None:
            on_hit(bounce, ray, geom, prim, t, d)
        ray, o, d, o32, d32 = _kernels.background_bounce(
            geom, prim, o, d, ray, weight, out, *faces, offset, shift
        )
    return out


def adaptive_background(
    scene: Scene,
    instrument: Instrument,
    *,
    pose: Pose | None = None,
    max_bounces: int = 4,
    illumination: Beam | None = None,
    levels: int = _BACKGROUND_LEVELS,
    tolerance: float = _BACKGROUND_TOLERANCE,
    probes: tuple[np.ndarray, np.ndarray] | None = None,
    rel_error: float = _BACKGROUND_REL_ERROR,
) -> np.ndarray:
    r"""Each SPAD's background coupling [m^2] by an adaptive quadtree over its image.

    The coupling of SPAD :math:`i` is
    :math:`\int_i W_0 T\, \rho_d / \pi` over the receiver rays that land on it
    (module docstring), evaluated on the instrument's fixed quadrature
    (:func:`background_quadrature`: cells of ``pitch / 2**levels``, aligned to
    the SPAD grid, landing and weights traced once per instrument), with the
    radiance factor :math:`\rho_d/\pi` (Lambertian: independent of the
    direction, so constant over a face of one material) found adaptively
    (adaptive supersampling: T. Whitted, "An improved illumination model for
    shaded display", Commun. ACM 23, 343, 1980; on stratified samples,
    D. P. Mitchell, "Generating antialiased images at low sampling densities",
    SIGGRAPH 1987). One ray per SPAD pitch first (the margin's cells included,
    so that edges next to the array's border are seen); a cell whose factor
    differs from one of its 8 neighbours', or from that of a ``probe`` inside
    it, is a candidate, :math:`\Delta_c` its largest difference. Where an
    edge crosses a cell that is not split, taking the factor of its one ray
    (its representative, a point uniform on the cell: :func:`_representatives`;
    until session 24 every cell's ray lay in its corner finest cell, which biased
    the cells left unsplit at an edge by up to their width) for the whole cell
    has the variance
    :math:`(w_c\Delta_c)^2 p(1-p) \le (w_c \Delta_c)^2/4`, :math:`p` the
    cell's share on one side and :math:`w_c` its weight; a SPAD's
    candidates are split into 2 x 2 (three new rays traced, the fourth keeps
    the parent's) while the bound summed over its candidates, and those left
    at coarser levels,

    .. math::

        \sigma_i^2 = \sum_c (w_{ci} \Delta_c)^2 / 4 ,

    exceeds ``rel_error`` times its estimate (error-driven refinement: the
    variance form of Mitchell's contrast test, as in J. Painter and K. Sloan,
    "Antialiased ray tracing by adaptive progressive refinement", SIGGRAPH
    1989), down to the finest cells. A cell that was not split gives every
    quadrature ray in it its factor. A pitch cell that a probe fell in takes
    the first such probe's factor (a point of the cell, as its own ray is)
    instead of tracing its own ray.

    Where every SPAD sees surfaces of one material this is exact up to the
    quadrature; where an edge crosses a SPAD its error is that of the
    scrambled net of :math:`4^{levels}` rays (:func:`_scrambled_net`: for an
    edge, rms :math:`\propto n^{-3/4}` as measured, as a stratified sample's) or the bound
    above. A feature that lies between rays one pitch apart is missed unless
    a probe meets it (adaptive sampling is biased there: D. Kirk and J. Arvo,
    "Unbiased sampling techniques for image synthesis", SIGGRAPH 1991):
    ``probes`` are other rays' sensor positions (m, 2) [m] and radiance
    factors (m,), those of the column's own receiver rays in
    :func:`trace_position` (~5 random ones per SPAD). Cells differ where their
    factors differ by more than ``tolerance`` times the larger; a negative
    ``tolerance`` splits every cell (every ray traced: :func:`full_background`
    of the same quadrature, to rounding); ``rel_error = 0`` splits every
    candidate. ``pose`` and ``illumination`` as in :func:`trace_position`.
    """
    beam = instrument.beam if illumination is None else illumination
    if pose is not None and pose.is_identity:
        pose = None
    if pose is not None:
        beam = beam.posed(pose)
    return _adaptive_background(
        scene,
        background_quadrature(instrument, levels),
        pose,
        max_bounces,
        beam.kernel_params(),
        tolerance,
        probes,
        rel_error,
    )


def _adaptive_background(
    scene: Scene,
    quad: BackgroundQuadrature,
    pose: Pose | None,
    max_bounces: int,
    beam_args: tuple,
    tolerance: float,
    probes: tuple[np.ndarray, np.ndarray] | None,
    rel_error: float = _BACKGROUND_REL_ERROR,
) -> np.ndarray:
    """:func:`adaptive_background` on the quadrature ``quad``, the beam's kernel arguments given."""
    kx, ky = quad.q.shape[:2]
    step = quad.pitch_cells
    nx0, ny0 = kx // step, ky // step
    fine_m = 2.0 * quad.half_m / np.array([kx, ky])
    # the factors of the current level's cells, coarse to fine; each cell that is
    # not split adds its factor times its quadrature weight (_kernels.tree_level). A
    # pitch cell that a probe fell in takes the first such probe's factor (a point of
    # the cell, like its own ray: _kernels.probe_cells); the others trace their own ray.
    out = np.zeros(quad.n_spad)
    acc_var = np.zeros(quad.n_spad)
    level = np.zeros((nx0, ny0))
    own_ray = np.ones((nx0, ny0), bool)  # the cell's factor is that of its quadrature ray
    if probes is None:
        probes = (np.zeros((0, 2)), np.zeros(0))
    probe_f = np.ascontiguousarray(probes[1], dtype=np.float64)
    probe_a, probe_b = _kernels.probe_cells(
        np.ascontiguousarray(probes[0], dtype=np.float64), probe_f, quad.half_m, fine_m, step,
        level, own_ray,
    )  # fmt: skip
    ta, tb = np.nonzero(own_ray)
    lookup = quad.rep_lookup
    q_rays, d_rays = quad.q.reshape(-1, 3), quad.d.reshape(-1, 3)
    r = lookup[0][0][ta, tb]
    level[ta, tb] = _radiance_factor(scene, q_rays[r], d_rays[r], pose, max_bounces, beam_args)
    ia, ib = np.indices((nx0, ny0)).reshape(2, -1)
    own = level.ravel()
    depth = 0
    while True:
        last = step == 1  # the finest cells: none is split, and no grid is needed
        split = _kernels.tree_level(
            level, ia, ib, own, ky // step, probe_a, probe_b, probe_f, step, tolerance,
            rel_error, not last, *quad.cells[depth], out, acc_var,
        )  # fmt: skip
        if not split.any():
            return out
        parent = own[split]
        ia, ib = ia[split], ib[split]
        ia = (2 * ia[:, None] + np.array([0, 0, 1, 1])).ravel()
        ib = (2 * ib[:, None] + np.array([0, 1, 0, 1])).ravel()
        own = np.repeat(parent, 4)
        # the child that holds the parent's representative (_representatives) has the
        # parent's ray: traced already unless the parent (a pitch cell) took a probe's factor
        flat, kept = lookup[depth + 1]
        new = ~kept[ia, ib]
        if depth == 0:
            new |= ~own_ray[ia // 2, ib // 2]
        step //= 2
        depth += 1
        r = flat[ia[new], ib[new]]
        own[new] = _radiance_factor(scene, q_rays[r], d_rays[r], pose, max_bounces, beam_args)
        if step > 1:
            nx, ny = level.shape
            level = np.broadcast_to(level[:, None, :, None], (nx, 2, ny, 2)).reshape(2 * nx, 2 * ny)
            level[ia, ib] = own
        else:
            level = np.zeros((1, 1))


def full_background(
    scene: Scene,
    instrument: Instrument,
    *,
    pose: Pose | None = None,
    max_bounces: int = 4,
    illumination: Beam | None = None,
    levels: int = _BACKGROUND_LEVELS,
    seed: int = _BACKGROUND_SEED,
) -> np.ndarray:
    r"""Each SPAD's background coupling [m^2] from every ray of a quadrature (a reference).

    :math:`\sum_r w_r\, \rho_{d,r}/\pi` over all :math:`4^{levels}` rays per
    pitch cell of :func:`background_quadrature` (``levels``, ``seed``), each
    traced: no cell takes another's factor, so this is an unbiased estimate of
    the coupling (the quadrature's points are each uniform on their pitch cell
    and the pupil) whatever the scene, with the error of a scrambled net (its
    own error: two ``seed`` s, independent scrambles). Arguments as in
    :func:`adaptive_background`.
    """
    beam = instrument.beam if illumination is None else illumination
    if pose is not None and pose.is_identity:
        pose = None
    if pose is not None:
        beam = beam.posed(pose)
    quad = background_quadrature(instrument, levels, seed)
    q, d = quad.q.reshape(-1, 3), quad.d.reshape(-1, 3)
    out = np.zeros(quad.n_spad)
    for i0 in range(0, len(q), 4 * _CHUNK_RAYS):
        sl = slice(i0, i0 + 4 * _CHUNK_RAYS)
        landed = np.flatnonzero(quad.spad[sl] >= 0) + i0
        factor = _radiance_factor(
            scene, q[landed], d[landed], pose, max_bounces, beam.kernel_params()
        )
        out += np.bincount(quad.spad[landed], quad.weight[landed] * factor, minlength=quad.n_spad)
    return out


def _forward(
    scene: Scene,
    instrument: Instrument,
    n_rays: int,
    max_bounces: int,
    rng: np.random.Generator,
    tally: Tally,
    beam: Beam,
    pose: Pose | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Forward beam rays (``beam`` in the scene frame) along pure specular chains onto the sensor.

    Returns the SPAD hit by each ray (-1 if none) and its energy fraction.
    """
    o, d = beam.sample(n_rays, rng=rng)
    idx = np.arange(n_rays)
    weight = np.full(n_rays, 1.0 / n_rays)
    path = np.zeros(n_rays)
    spad_hit = np.full(n_rays, -1)
    energy = np.zeros(n_rays)
    for bounce in range(max_bounces + 1):
        if idx.size == 0:
            break
        hits = scene.intersect(o, d)
        if bounce > 0:
            # back at the instrument before the next scene surface?
            oi, di = (
                (o, d) if pose is None else (pose.inverse_points(o), pose.inverse_directions(d))
            )
            geom, _p, t_inst = instrument.embree.intersect(oi, di)
            home = (geom >= 0) & (t_inst < hits.t)
            if home.any():
                spad, res = instrument.land(oi[home], di[home])
                got = spad >= 0
                j = idx[home][got]
                e = weight[j] * res.throughput[got] * instrument.filter_transmission
                back = path[j] - _pupil_start(oi[home][got], di[home][got], instrument)
                spad_hit[j], energy[j] = spad[got], e
                tally.add(spad[got], back / C_M_S, e)
            keep = ~home & hits.hit
        else:
            keep = hits.hit
        if bounce == max_bounces:
            break
        face = hits.face[keep]
        specular = scene.face_property("specular", face)
        chain = (specular > 0) & np.isinf(scene.face_property("gloss", face))
        sel = np.flatnonzero(keep)[chain]
        idx = idx[sel]
        weight[idx] *= specular[chain]
        path[idx] += hits.t[sel]
        normal = hits.normal[sel]
        d = reflect(d[sel], normal)
        o = hits.point[sel] + _surface_offset_m(scene) * normal
    return spad_hit, energy


def _variance_from_moments(s1: np.ndarray, s2: np.ndarray, n: int) -> np.ndarray:
    """Variance of totals of ``n`` i.i.d. per-ray terms Y (already divided by n).

    The total is a sum of n i.i.d. terms whose variance is
    n Var(Y) = sum(Y^2) - (sum Y)^2 / n, with the unbiased n / (n - 1).
    """
    return np.maximum(s2 - s1 * s1 / n, 0.0) * n / max(n - 1, 1)


def _macro_variance(layout: SensorLayout, spad: np.ndarray, contribution: np.ndarray) -> np.ndarray:
    """Variance of the macro-pixel totals of i.i.d. per-ray contributions (and last, the array's).

    Each ray's contribution counts towards the macro-pixel of the SPAD it landed on.
    """
    s1, s2, _ = _kernels.landed_sums(
        spad, contribution, contribution, 1.0, layout.macro_of_spad, layout.n_macro, layout.n_spad
    )
    return _variance_from_moments(s1, s2, len(spad))


def centre_rays(instrument: Instrument, pose: Pose | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Origins and unit directions (n_macro, 3) of the macro-pixels' centre rays (scene frame).

    :attr:`Instrument.macro_centre_rays`, placed by ``pose``.
    """
    o, d = instrument.macro_centre_rays
    if pose is not None:
        return pose.points(o), pose.directions(d)
    return o.copy(), d.copy()


def _truth(scene: Scene, instrument: Instrument, pose: Pose | None) -> Truth:
    """What each macro-pixel's centre ray (:func:`centre_rays`) hits."""
    o, d = centre_rays(instrument, pose)
    hits = scene.intersect(o, d)
    reflectivity = sum(scene.face_property(k, hits.face) for k in ("diffuse", "specular", "retro"))
    cos = np.abs(np.einsum("ij,ij->i", hits.normal, d))
    return Truth(
        range_m=np.where(hits.hit, hits.t, np.nan),
        reflectivity=np.where(hits.hit, reflectivity, np.nan),
        incidence_rad=np.where(hits.hit, np.arccos(np.clip(cos, 0.0, 1.0)), np.nan),
        material=tuple(str(m) for m in scene.face_property("material", hits.face)),
        object_id=hits.object_id,
    )


def _backward_chunked(
    scene: Scene,
    instrument: Instrument,
    n: int,
    max_bounces: int,
    rng: np.random.Generator,
    tally: Tally,
    beam_args: tuple,
    pose: Pose | None,
    sampling: _PupilSampling,
    probes: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """:func:`_backward` over fixed-size chunks, one chunk per worker thread at a time.

    Returns the variance of each macro-pixel's signal estimate (and last, of
    the whole array's), the background coupling per SPAD [m^2], the
    geometric weight that landed on each SPAD [m^2 sr] (the denominator of
    :func:`background_ratio`) and, with ``probes``, the sensor positions
    (m, 2) [m] and background radiance factors (m,) of the rays that landed
    (for :func:`adaptive_background`), else None. Each chunk
    reduces its rays to sums (:func:`raycast._kernels.landed_sums`), so no
    per-ray array outlives it.

    Chunk sizes and seeds depend only on ``n`` and ``rng``, and results are
    merged in chunk order, so the estimate is identical for any thread count.
    Inside a chunk every Embree query runs on its worker (``serial_queries``):
    whole chunks run in parallel, numpy work included, not only the queries.
    """
    sizes = [min(_CHUNK_RAYS, n - i) for i in range(0, n, _CHUNK_RAYS)]
    seeds = rng.integers(0, 2**63, size=len(sizes))
    tallies = [Tally.empty(tally.n_spad) for _ in sizes]
    layout = instrument.layout

    counted = current_tally()  # the worker threads count their rays into the caller's

    def one(k: int) -> tuple[np.ndarray, ...]:
        with serial_queries(), counted.joined() if counted is not None else nullcontext():
            spad, sig, bg, weight, uv = _backward(
                scene,
                instrument,
                sizes[k],
                max_bounces,
                np.random.default_rng(seeds[k]),
                tallies[k],
                beam_args,
                pose,
                sampling,
            )
        # each chunk estimated the total with its own n: reweight to the whole
        scale = sizes[k] / n
        for arr in tallies[k].energy:
            arr *= scale
        landed = spad >= 0
        w_spad = np.bincount(spad[landed], weight[landed] * scale, minlength=layout.n_spad)
        probe = (weight > 0.0) if probes else np.zeros(len(weight), bool)
        return (
            *_kernels.landed_sums(
                spad, sig, bg, scale, layout.macro_of_spad, layout.n_macro, layout.n_spad
            ),
            w_spad,
            uv[probe],
            bg[probe] / weight[probe],
        )

    threads = instrument.embree.threads
    if threads > 1 and len(sizes) > 1:
        parts = list(executor(threads).map(one, range(len(sizes))))
    else:
        parts = [one(k) for k in range(len(sizes))]
    for t in tallies:
        tally.spad += t.spad
        tally.delay += t.delay
        tally.energy += t.energy
    s1, s2, bg_spad, w_spad = (np.sum(x, axis=0) for x in list(zip(*parts, strict=True))[:4])
    found = None
    if probes:
        found = (np.concatenate([p[4] for p in parts]), np.concatenate([p[5] for p in parts]))
    return _variance_from_moments(s1, s2, n), bg_spad, w_spad, found


def trace_position(
    scene: Scene,
    instrument: Instrument,
    *,
    rays: int,
    rng: np.random.Generator,
    max_bounces: int = 4,
    forward_rays: int | None = None,
    illumination: Beam | None = None,
    pose: Pose | None = None,
    background: str = "rays",
    background_levels: int = _BACKGROUND_LEVELS,
) -> OpticalResponse:
    """Optical response of one scan position (the galvos as set in ``instrument``).

    Parameters
    ----------
    scene : Scene
    instrument : Instrument
    rays : int
        Receiver rays, sampled over the entrance pupil and the array's field.
    rng : numpy.random.Generator
    max_bounces : int
        Cap on scene vertices per path (specular chains).
    forward_rays : int, optional
        Beam rays for pure specular paths; default ``rays`` when the scene has
        a perfect mirror, else 0.
    illumination : GaussianBeam, LineBeam or FlashBeam, optional
        The outgoing light in the instrument frame [default: ``instrument.beam``,
        the laser's Gaussian beam]. A ``LineBeam`` models a line laser, a
        ``FlashBeam`` the wide emitter of a flash (multizone) sensor.
    pose : Pose, optional
        Placement of the instrument in the scene (a scanning head turned
        towards its column) [default: the identity]. Delays do not change:
        the pose is rigid.
    background : {"rays", "ratio", "adaptive", "coverage"}
        The background coupling per SPAD: the plain estimator over the rays
        that land on it (``rays``), its ratio to their geometric weight
        times the receiver's per-SPAD geometry (``ratio``,
        :func:`background_ratio`), the adaptive quadrature of each SPAD's
        image with its own rays (``adaptive``, :func:`adaptive_background`),
        or the visible faces' exact areas in each SPAD's image (``coverage``,
        :func:`raycast.coverage.coverage_background`; what a line column with a
        few receiver rays per SPAD uses).
    background_levels : int
        The adaptive quadrature's depth (:func:`background_quadrature`): cells of
        ``pitch / 2**background_levels`` at the finest [4]; the scan passes
        ``numerics.background_levels``.

    Returns
    -------
    OpticalResponse
    """
    layout = instrument.layout
    tally = Tally.empty(layout.n_spad)
    if pose is not None and pose.is_identity:
        pose = None
    beam = instrument.beam if illumination is None else illumination
    if pose is not None:
        beam = beam.posed(pose)
    # the instrument's own calibration (pupil, image Jacobian and blur, traced once per
    # instrument) is not this position's work: made before the count starts, so that
    # rays_traced does not depend on which position or worker made it first
    sampling = _PupilSampling.of(instrument)
    _ = instrument.macro_centre_rays
    beam_args = beam.kernel_params()
    if background == "adaptive":
        background_quadrature(instrument, background_levels)
    elif background == "coverage":
        from raycast.coverage import prepare_coverage

        prepare_coverage(scene, instrument)
    elif background not in ("rays", "ratio"):
        raise ValueError(
            f"background = {background!r}: expected 'rays', 'ratio', 'adaptive' or 'coverage'"
        )
    # counted per call (and its worker threads), so that concurrent traces on shared
    # scenes each report their own rays
    with counting_rays() as counted:
        var_macro, bg_coupling, bg_weight, probes = _backward_chunked(
            scene,
            instrument,
            rays,
            max_bounces,
            rng,
            tally,
            beam_args,
            pose,
            sampling,
            probes=background == "adaptive",
        )
        if forward_rays is None:
            forward_rays = rays if scene.has_mirror else 0
        if forward_rays > 0:
            spad_f, energy_f = _forward(
                scene, instrument, forward_rays, max_bounces, rng, tally, beam, pose
            )
            var_macro += _macro_variance(layout, spad_f, energy_f)
        truth = _truth(scene, instrument, pose)
        if background == "adaptive":
            bg_coupling = _adaptive_background(
                scene,
                background_quadrature(instrument, background_levels),
                pose,
                max_bounces,
                beam_args,
                _BACKGROUND_TOLERANCE,
                probes,
                _BACKGROUND_REL_ERROR,
            )
        elif background == "coverage":
            from raycast.coverage import coverage_background

            bg_coupling = coverage_background(scene, instrument, pose=pose, max_bounces=max_bounces)
    if background == "ratio":
        geometry = background_geometry(instrument)  # before the count: the instrument's
        bg_coupling = background_ratio(bg_coupling, bg_weight, geometry, layout)
    spad_s, delay_s, energy_s = tally.arrays()
    return OpticalResponse(
        layout=layout,
        signal_spad=spad_s,
        signal_delay_s=delay_s,
        signal_fraction=energy_s,
        signal_std_error=np.sqrt(var_macro[:-1]),
        array_std_error=float(np.sqrt(var_macro[-1])),
        background_coupling_m2=bg_coupling,
        truth=truth,
        rays_traced=counted.n,
    )
