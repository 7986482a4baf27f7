"""The instrument: receiver optics, galvos and laser as one Embree scene, traced sequentially.

Every element is a real mesh in one instrument Embree scene. A ray batch is
traced element by element: at each step Embree finds the first element each
ray meets, and the element's exact ``interact`` decides (reflect / refract,
pass through a hole or beside an aperture, or be blocked). A ray that meets an
element out of the expected order, or leaves before meeting them all, is
absorbed by the housing: the instrument has no stray paths unless
``optics.InstrumentParams`` adds them on purpose.

Frame: the boresight (zero scan command) leaves along ``+z``. With galvos the
Y mirror sits at the origin; without them the bare holed OAP faces ``+z`` with
its centre at the origin.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from raycast import _kernels
from raycast._embree import EmbreeScene
from raycast.beam import GaussianBeam
from raycast.elements import FlatMirror, ParabolicMirror, ThinLens
from raycast.galvo import GalvoPair, GalvoParams
from raycast.receiver import ReceiverParams, SensorPlane, build_receiver
from raycast.sensor import SensorLayout

__all__ = ["Instrument", "build_instrument", "TraceResult"]

Element = FlatMirror | ParabolicMirror | ThinLens

# Rays restart this far past an element so that they do not hit it again [m].
_RESTART_OFFSET_M = 1e-7
# A re-hit of the element just interacted with closer than this is the mesh's
# chord error (~1 um for the OAP mesh), not a second interaction [m].
_CHORD_HIT_M = 1e-4
# Distance of the laser source behind the OAP [m] (only its direction matters).
_LASER_BACKSET_M = 0.03
# Collimated test bundles start this far in front of the pupil plane [m].
_APPROACH_M = 1.0
# Extra radius of the pupil sampling disc for off-axis field points [m].
_PUPIL_MARGIN_M = 0.5e-3
# Gap between the lens rim and a separate emitter (bare-lens receiver) [m].
_EMITTER_GAP_M = 5e-3


@dataclass(frozen=True)
class TraceResult:
    """Rays after a sequential trace (only ``alive`` rows are meaningful)."""

    origin: np.ndarray  # (n, 3) last interaction point [m] (unset where not alive)
    direction: np.ndarray  # (n, 3) (unset where not alive)
    throughput: np.ndarray  # (n,) product of element throughputs [-] (1 where not alive)
    alive: np.ndarray  # (n,) bool: met every element in order and left
    spad: np.ndarray  # (n,) SPAD landed on (-1: none, or not landed: ``trace(land=False)``)


@dataclass(frozen=True, eq=False)
class Instrument:
    """Receiver + scanner + laser geometry.

    Attributes
    ----------
    elements : tuple
        All optical elements; index = Embree geomID of the instrument scene.
    receive : tuple of int
        Element indices in the order the return meets them (scene -> sensor).
    transmit : tuple of int
        Element indices the laser meets after leaving its source (-> scene).
    sensor : SensorPlane
    laser_origin, laser_direction : (3,) float
        Laser source position [m] and direction before the instrument.
    pupil_centre : (3,) float
        The exit pupil lies where the beam's centre ray passes closest to this
        point when no element follows the laser (OAP centre, or the emitter) [m].
    filter_transmission : float
        Band-pass filter transmission in front of the sensor [-].
    beam_waist_m, divergence_rad : float
        The laser's Gaussian beam at the exit pupil.
    focus_offset_m : float
        Sensor displacement from best focus [m].
    threads : int
        Threads per Embree query (0 = one per core).
    """

    elements: tuple[Element, ...]
    receive: tuple[int, ...]
    transmit: tuple[int, ...]
    sensor: SensorPlane
    laser_origin: np.ndarray
    laser_direction: np.ndarray
    pupil_centre: np.ndarray
    filter_transmission: float
    beam_waist_m: float
    divergence_rad: float
    focus_offset_m: float = 0.0
    threads: int = 0

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("embree", None)
        state.pop("_packed", None)
        state.pop("_packed_sensor", None)
        return state

    @cached_property
    def embree(self) -> EmbreeScene:
        return EmbreeScene([e.mesh() for e in self.elements], self.threads)

    @cached_property
    def _packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Element type codes, parameter rows and throughputs for the kernels."""
        packed = [e.pack() for e in self.elements]
        params = np.zeros((len(packed), _kernels.N_PARAMS))
        for i, (_code, row) in enumerate(packed):
            params[i, : row.size] = row
        return (
            np.array([c for c, _row in packed], dtype=np.int64),
            params,
            np.array([e.throughput for e in self.elements]),
        )

    @cached_property
    def _packed_sensor(self) -> np.ndarray:
        """The sensor plane for :func:`raycast._kernels.trace_step`."""
        s = self.sensor
        return np.concatenate(
            [s.centre, s.normal, s.u, s.v, [s.layout.pitch_m, s.layout.n_cols, s.layout.n_rows]]
        )

    @property
    def layout(self) -> SensorLayout:
        return self.sensor.layout

    @cached_property
    def receive_transmission(self) -> float:
        """Product of every receive-path efficiency at the laser wavelength [-]."""
        t = self.filter_transmission
        for i in self.receive:
            t *= self.elements[i].throughput
        return float(t)

    @property
    def lens(self) -> ThinLens:
        """The last receive element: the lens in front of the sensor."""
        lens = self.elements[self.receive[-1]]
        assert isinstance(lens, ThinLens)
        return lens

    def trace(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        sequence: tuple[int, ...],
        *,
        land: bool = False,
    ) -> TraceResult:
        """Trace rays through ``sequence`` of elements (see module docstring).

        Every element may be passed beside or through (holes) any number of
        times, so the loop bound is the sequence length plus one pass per element.
        With ``land``, ``TraceResult.spad`` holds the SPAD each alive ray lands on.
        """
        embree = self.embree
        (res_o, res_d, res_tp, res_alive, res_spad, ids, o, d, tp, stage, last, o32, d32) = (
            _kernels.trace_init(_c_array(origins), _c_array(directions), embree.origin_m)
        )
        expected = np.array([*sequence, -1], dtype=np.int64)
        etypes, params, element_throughput = self._packed
        sensor = self._packed_sensor if land else np.zeros(0)
        m = len(ids)
        for _ in range(2 * (len(sequence) + len(self.elements)) + 1):
            if m == 0:
                break
            geom, _prim, t = embree.intersect_local(o32[:m], d32[:m])
            m = _kernels.trace_step(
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
                embree.origin_m,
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
                len(sequence),
                _CHORD_HIT_M,
                _RESTART_OFFSET_M,
            )
        # rays still inside after the bound are lost in the housing (res_alive False)
        return TraceResult(res_o, res_d, res_tp, res_alive, res_spad)

    @cached_property
    def beam(self) -> GaussianBeam:
        """The outgoing beam: the laser's centre ray traced through ``transmit``."""
        res = self.trace(self.laser_origin[None], self.laser_direction[None], self.transmit)
        if not res.alive[0]:
            raise ValueError("the laser's centre ray does not leave the instrument")
        direction = res.direction[0]
        if self.transmit:
            origin = res.origin[0]
        else:
            rel = self.pupil_centre - self.laser_origin
            origin = self.laser_origin + (rel @ direction) * direction
        return GaussianBeam(origin, direction, self.beam_waist_m, self.divergence_rad)

    def effective_area_m2(self, direction: np.ndarray | None = None, n_grid: int = 400) -> float:
        """Clear collecting area for a collimated bundle from far away [m^2].

        A regular grid of parallel rays travelling against ``direction`` (default
        the beam's) crosses the pupil plane; the area is the number of rays that
        reach the sensor array times the grid cell area (midpoint rule).
        """
        b = self.beam.direction if direction is None else np.asarray(direction, float)
        pts, h = self._pupil_grid(n_grid)
        _alive, spad, _uv = self._land_bundle(pts, b / np.linalg.norm(b))
        return float(np.count_nonzero(spad >= 0) * h * h)

    def _aperture_extent_m(self) -> float:
        sizes = []
        for e in self.elements:
            if isinstance(e, ParabolicMirror):
                sizes.append(2 * e.outer_radius_m)
            elif isinstance(e, ThinLens):
                sizes.append(2 * e.radius_m)
            else:
                sizes.append(2 * max(e.semi_axes_m))
        return max(sizes)

    def land(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, TraceResult]:
        """Trace rays from the scene through the receive path onto the sensor.

        Returns the SPAD index hit (-1 if lost) and the trace (for throughput).
        """
        res = self.trace(origins, directions, self.receive, land=True)
        return res.spad, res

    def _pupil_grid(self, n_grid: int) -> tuple[np.ndarray, float]:
        """(n, 3) midpoints of a square grid on the pupil plane covering every element."""
        beam = self.beam
        e1, e2 = beam.transverse_axes()
        # coaxial receivers gather around the beam; a bare lens around its own centre
        centre = self.lens.centre if len(self.receive) == 1 else beam.origin
        half = 0.55 * self._aperture_extent_m()
        h = 2 * half / n_grid
        g = -half + h * (np.arange(n_grid) + 0.5)
        gu, gv = np.meshgrid(g, g, indexing="ij")
        plane_centre = centre - ((centre - beam.origin) @ beam.direction) * beam.direction
        return plane_centre + gu.reshape(-1, 1) * e1 + gv.reshape(-1, 1) * e2, h

    def _land_bundle(
        self, points: np.ndarray, direction: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A collimated bundle arriving against ``direction`` through pupil ``points``.

        Returns alive mask, SPAD index and sensor (u, v) of each ray.
        """
        start = points + _APPROACH_M * direction
        res = self.trace(start, np.broadcast_to(-direction, start.shape), self.receive)
        spad = np.full(len(points), -1, dtype=np.int64)
        uv = np.full((len(points), 2), np.nan)
        if res.alive.any():
            spad[res.alive], uv[res.alive] = self.sensor.land(
                res.origin[res.alive], res.direction[res.alive]
            )
        return res.alive, spad, uv

    def direction_of(self, t: np.ndarray) -> np.ndarray:
        """Unit scene directions for tangent offsets ``t`` (n, 2) from the beam axis."""
        e1, e2 = self.beam.transverse_axes()
        d = self.beam.direction + t[:, :1] * e1 + t[:, 1:] * e2
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    @cached_property
    def pupil(self) -> tuple[np.ndarray, float]:
        """Centre and radius of a disc on the pupil plane holding the whole entrance aperture.

        A bare lens whose plane is the pupil plane (the ``lens`` receiver: the
        emitter sits beside it) is its own aperture stop for every direction:
        the disc is its rim. Otherwise it is found from the on-axis collimated
        bundle that reaches the sensor plane, widened for the field of view of
        the array [m]. Receiver rays are sampled on this disc, so a tight
        disc wastes no rays on the housing (the generic disc of a bare lens
        would lose 39 % of them).
        """
        b = self.beam
        if len(self.receive) == 1:
            lens = self.lens
            in_plane = abs((lens.centre - b.origin) @ b.direction) < 1e-12
            if in_plane and abs(abs(lens.axis @ b.direction) - 1.0) < 1e-12:
                # one part in 10^9 for rounding at the rim
                return lens.centre.copy(), float(lens.radius_m * (1.0 + 1e-9))
        pts, h = self._pupil_grid(201)
        alive, _spad, _uv = self._land_bundle(pts, self.beam.direction)
        if not alive.any():
            raise ValueError("no on-axis ray reaches the sensor: the receiver is misaligned")
        centre = pts[alive].mean(axis=0)
        radius = np.linalg.norm(pts[alive] - centre, axis=1).max()
        return centre, float(radius * 1.05 + 2 * h + _PUPIL_MARGIN_M)

    @cached_property
    def macro_centre_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Origins and unit directions (n_macro, 3) of the macro-pixels' centre rays.

        The centre ray leaves the pupil centre in the direction imaged on the
        macro-pixel centre (inverse of :attr:`image_jacobian`). Read-only.
        """
        uv0, jac = self.image_jacobian
        t = (self.layout.macro_centres_m - uv0) @ np.linalg.inv(jac).T
        d = self.direction_of(t)
        o = np.ascontiguousarray(np.broadcast_to(self.pupil[0], d.shape))
        for a in (o, d):
            a.flags.writeable = False
        return o, d

    @cached_property
    def image_blur_m(self) -> float:
        """Largest distance on the sensor of a direction's rays from their centroid [m].

        The aberrations and defocus of the receiver: collimated bundles over the
        whole pupil grid, from the directions imaged on the array's centre and
        corners, land spread around their centroid; this is the largest such
        spread. The blur grows with the field, and the sampled field must reach
        beyond the array by the blur of its own edge, so the corners are
        measured again that much further out (one fixed-point step).
        """
        pts, _h = self._pupil_grid(41)
        uv0, jac = self.image_jacobian
        inv = np.linalg.inv(jac)
        lay = self.layout
        half = 0.5 * np.array([lay.n_cols, lay.n_rows]) * lay.pitch_m

        def largest_spread(h: np.ndarray, centre: bool) -> float:
            blur = 0.0
            corners = [(su * h[0], sv * h[1]) for su in (-1, 1) for sv in (-1, 1)]
            for x in ([(0.0, 0.0)] if centre else []) + corners:
                direction = self.direction_of((inv @ (np.array(x) - uv0))[None])[0]
                alive, _spad, uv = self._land_bundle(pts, direction)
                if alive.any():
                    spread = uv[alive] - uv[alive].mean(axis=0)
                    blur = max(blur, float(np.sqrt((spread**2).sum(axis=1).max())))
            return blur

        first = largest_spread(half, centre=True)
        return max(first, largest_spread(half + 1.5 * first, centre=False))

    @cached_property
    def image_jacobian(self) -> tuple[np.ndarray, np.ndarray]:
        """Sensor position of a far-field direction: ``uv = uv0 + J t`` [m, m per unit tan].

        Measured by landing collimated bundles from the boresight and from two
        small tangent offsets along the beam's transverse axes.
        """
        pts, _h = self._pupil_grid(41)
        delta = 1e-4
        means = []
        for t in ([0.0, 0.0], [delta, 0.0], [0.0, delta]):
            direction = self.direction_of(np.array([t]))[0]
            alive, _spad, uv = self._land_bundle(pts, direction)
            means.append(uv[alive].mean(axis=0))
        uv0 = means[0]
        jac = np.stack([(means[1] - uv0) / delta, (means[2] - uv0) / delta], axis=1)
        return uv0, jac


def build_instrument(
    receiver: ReceiverParams,
    galvo: GalvoParams,
    *,
    pitch_m: float,
    filter_transmission: float,
    beam_waist_m: float,
    divergence_rad: float,
    scan_mech_rad: tuple[float, float] = (0.0, 0.0),
    threads: int = 0,
) -> Instrument:
    """Assemble the lab-style instrument: laser through the OAP hole, galvos, OAP, lens, sensor.

    Parameters
    ----------
    receiver, galvo : the [receiver] and [galvo] sections.
    pitch_m : SPAD pitch [m].
    filter_transmission : band-pass filter transmission [-].
    beam_waist_m, divergence_rad : the laser's Gaussian beam.
    scan_mech_rad : (float, float)
        Mechanical angles of the X and Y galvo mirrors [rad] (optical = 2x).
    """
    layout = SensorLayout(
        n_rows=receiver.sensor_rows,
        n_cols=receiver.sensor_cols,
        pitch_m=pitch_m,
        macro_size=receiver.macro_size,
    )
    use_galvo = galvo.enabled and receiver.type == "oap_lens"
    if use_galvo:
        centre = GalvoPair.input_point(galvo)
        a, r = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])
        galvos = list(GalvoPair(galvo, *scan_mech_rad).mirrors())
    else:
        centre = np.zeros(3)
        a, r = np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])
        galvos = []
    rx, sensor = build_receiver(receiver, layout, centre, a, r)
    elements = (*galvos, *rx)
    n_g = len(galvos)
    receive = tuple(range(n_g - 1, -1, -1)) + tuple(range(n_g, len(elements)))
    transmit = tuple(range(n_g))
    if receiver.type == "lens":
        # a separate emitter just beside the lens, in the lens plane
        laser_origin = centre + (0.5 * receiver.lens_diameter_m + _EMITTER_GAP_M) * sensor.u
        pupil = laser_origin
    else:
        # behind the OAP, on its collimated axis: the beam leaves through the hole
        laser_origin = centre - _LASER_BACKSET_M * a
        pupil = centre
    return Instrument(
        elements,
        receive,
        transmit,
        sensor,
        laser_origin,
        a.copy(),
        pupil,
        filter_transmission,
        beam_waist_m,
        divergence_rad,
        receiver.focus_offset_m,
        threads,
    )


def _c_array(a: np.ndarray) -> np.ndarray:
    """``a`` as a writable C-contiguous float64 array (copied only when it is not one).

    One array type for the tracer's arrays (``_kernels.trace_init``): a read-only or
    strided view (a broadcast direction) is copied once here.
    """
    a = np.asarray(a, np.float64)
    if a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, np.float64, order="C")
