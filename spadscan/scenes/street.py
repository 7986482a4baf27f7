"""The built-in ``street`` scene: an urban street seen from a car's roof-mounted LiDAR.

Frame (``docs/scenes.md``): metres, origin at the instrument's exit pupil,
+x right, +y down, +z forward. The road plane is y = +1.6 (the sensor sits
1.6 m above it); sidewalks are kerbs of 0.15 m (their top is y = +1.45).
Everything is built from boxes, cylinders, spheres and planar quads with
fixed numbers, so two builds give identical vertices.

Layout across the street (x):

==================  ======================================================
x [m]               what
==================  ======================================================
-16 .. -8.75        left sidewalk (concrete); facades from x = -11.5
-8.75 .. -7.40      grass verge with trees and street lights
-7.40 .. -7.25      kerb stone (concrete)
-7.25 .. -5.25      parking strip (parked cars at -6.25), solid line at -5.25
-5.25 .. -1.75      oncoming lane (cars at -3.5), double centre line at -1.75
-1.75 .. +1.75      the sensor's lane (the sensor is at x = 0; the truck)
+1.75 .. +5.25      right lane (cars at +3.5), dashed line at +1.75
+5.25 .. +7.25      parking strip (parked cars at +6.25), solid line at +5.25
+7.25 .. +14        right sidewalk with kerb (concrete); facades from x = 11.25
==================  ======================================================

A zebra crossing spans the road at z = 40-43 m.

Along the street (z) the road runs from -2 m to 185 m, where a 20 m high
building closes it (a T junction), so no ray below the horizon travels
further than ~187 m: all truth ranges fit the 200 m window of the automotive
preset. Above the buildings is open sky (no geometry).
"""

from __future__ import annotations

from functools import cache
from typing import cast

import numpy as np
import trimesh

from raycast.scene import SceneObject
from spadscan.scenes._common import make_object

__all__ = ["build_street", "ROAD_Y_M", "SIDEWALK_Y_M", "STREET_END_Z_M"]

ROAD_Y_M = 1.6  # road plane, y is down: the sensor is 1.6 m above it
SIDEWALK_Y_M = 1.45  # top of the sidewalks and verge (0.15 m kerb)
STREET_END_Z_M = 185.0  # facade of the building that closes the street
_Z0 = -2.0  # road and sidewalks start just behind the sensor

# carriageway
_ROAD_X = (-7.25, 7.25)
_RIGHT_FACADE_X = 11.25
_LEFT_FACADE_X = -11.5


_UNIT_BOX = trimesh.creation.box()  # vertices at +-0.5, 12 outward faces


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> trimesh.Trimesh:
    """An axis-aligned box between the given bounds [m]."""
    lo, hi = np.array([x0, y0, z0]), np.array([x1, y1, z1])
    vertices = (lo + hi) / 2 + np.asarray(_UNIT_BOX.vertices) * (hi - lo)
    return trimesh.Trimesh(vertices=vertices, faces=np.array(_UNIT_BOX.faces), process=False)


def _panes(rects: list[tuple[float, float, float, float]], axis: int, at: float) -> trimesh.Trimesh:
    """Vertical rectangles in the plane ``x = at`` (axis 0: rects are (y0, y1, z0, z1))
    or ``z = at`` (axis 2: rects are (x0, x1, y0, y1)), two triangles each."""
    r = np.asarray(rects, dtype=np.float64)
    n = len(r)
    a, b = (1, 2) if axis == 0 else (0, 1)  # in-plane coordinates
    v = np.empty((n, 4, 3))
    v[:, :, axis] = at
    v[:, 0, a], v[:, 0, b] = r[:, 0], r[:, 2]
    v[:, 1, a], v[:, 1, b] = r[:, 1], r[:, 2]
    v[:, 2, a], v[:, 2, b] = r[:, 1], r[:, 3]
    v[:, 3, a], v[:, 3, b] = r[:, 0], r[:, 3]
    base = 4 * np.arange(n)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    return trimesh.Trimesh(vertices=v.reshape(-1, 3), faces=faces, process=False)


@cache
def _unit_cylinder(sections: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a cylinder of radius 1 and height 1 along z, centred at 0."""
    mesh = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=sections)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


@cache
def _unit_sphere() -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _placed(
    template: tuple[np.ndarray, np.ndarray],
    scale: tuple[float, float, float],
    axes: tuple[int, int, int],
    centre: tuple[float, float, float],
) -> trimesh.Trimesh:
    """``template`` scaled per axis, its x, y, z sent to world ``axes``, moved to ``centre``."""
    v, f = template
    out = np.empty_like(v)
    out[:, list(axes)] = v * np.asarray(scale)
    out += np.asarray(centre)
    return trimesh.Trimesh(vertices=out, faces=f.copy(), process=False)


def _vertical_cylinder(
    x: float, z: float, y_bottom: float, height: float, radius: float, sections: int = 12
) -> trimesh.Trimesh:
    """A cylinder standing on y = ``y_bottom`` (y down), axis through (x, z)."""
    return _placed(
        _unit_cylinder(sections), (radius, radius, height), (0, 2, 1), (x, y_bottom - height / 2, z)
    )


def _wheel(x: float, y: float, z: float) -> trimesh.Trimesh:
    """A tyre: cylinder of radius 0.32 m and width 0.22 m, axis along x."""
    return _placed(_unit_cylinder(16), (0.32, 0.32, 0.22), (1, 2, 0), (x, y, z))


def _sphere(x: float, y: float, z: float, radius: float) -> trimesh.Trimesh:
    return _placed(_unit_sphere(), (radius, radius, radius), (0, 1, 2), (x, y, z))


def _quads(rects: list[tuple[float, float, float, float]], y: float) -> trimesh.Trimesh:
    """Horizontal rectangles (x0, x1, z0, z1) in the plane ``y``, two triangles each."""
    r = np.asarray(rects, dtype=np.float64)
    n = len(r)
    v = np.empty((n, 4, 3))
    v[:, :, 1] = y
    v[:, 0, 0], v[:, 0, 2] = r[:, 0], r[:, 2]
    v[:, 1, 0], v[:, 1, 2] = r[:, 1], r[:, 2]
    v[:, 2, 0], v[:, 2, 2] = r[:, 1], r[:, 3]
    v[:, 3, 0], v[:, 3, 2] = r[:, 0], r[:, 3]
    base = 4 * np.arange(n)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])  # normals towards -y (up)
    return trimesh.Trimesh(vertices=v.reshape(-1, 3), faces=faces, process=False)


# --------------------------------------------------------------------------- road


def _markings() -> list[tuple[float, float, float, float]]:
    """Lane markings (x0, x1, z0, z1) [m], 0.15 m wide lines, a zebra crossing at 40-43 m."""
    z1 = STREET_END_Z_M
    rects = [
        (-5.325, -5.175, _Z0, z1),
        (5.175, 5.325, _Z0, z1),  # parking strip lines
        (-2.00, -1.85, _Z0, z1),
        (-1.65, -1.50, _Z0, z1),
    ]  # double centre line
    for k in range(21):  # dashed lane divider: 3 m dashes every 9 m
        z = 2.0 + 9.0 * k
        if z + 3.0 <= z1:
            rects.append((1.675, 1.825, z, z + 3.0))
    x = -7.0
    while x + 0.5 <= 7.0 + 1e-9:  # zebra: 0.5 m bars, 0.5 m gaps, 3 m long
        rects.append((x, x + 0.5, 40.0, 43.0))
        x += 1.0
    return rects


def _road_objects() -> list[SceneObject[trimesh.Trimesh]]:
    """Asphalt and markings tiling the plane y = 1.6 without overlap (no z-fighting)."""
    marks = _markings()
    xs = sorted({*_ROAD_X, *(m[0] for m in marks), *(m[1] for m in marks)})
    zs = sorted({_Z0, STREET_END_Z_M, *(m[2] for m in marks), *(m[3] for m in marks)})
    xs_a, zs_a = np.array(xs), np.array(zs)
    xc, zc = (xs_a[:-1] + xs_a[1:]) / 2, (zs_a[:-1] + zs_a[1:]) / 2
    painted = np.zeros((len(xc), len(zc)), dtype=bool)
    for x0, x1, z0, z1 in marks:
        painted |= ((xc > x0) & (xc < x1))[:, None] & ((zc > z0) & (zc < z1))[None, :]
    asphalt: list[tuple[float, float, float, float]] = []
    paint: list[tuple[float, float, float, float]] = []
    for i in range(len(xc)):  # merge runs along z of equal kind into one rectangle
        j = 0
        while j < len(zc):
            k = j
            while k + 1 < len(zc) and painted[i, k + 1] == painted[i, j]:
                k += 1
            (paint if painted[i, j] else asphalt).append((xs[i], xs[i + 1], zs[j], zs[k + 1]))
            j = k + 1
    return [
        make_object("road", [(_quads(asphalt, ROAD_Y_M), "asphalt")]),
        make_object("road_markings", [(_quads(paint, ROAD_Y_M), "road_marking")]),
    ]


def _roadside_objects() -> list[SceneObject[trimesh.Trimesh]]:
    g, s, z1 = ROAD_Y_M, SIDEWALK_Y_M, STREET_END_Z_M
    return [
        make_object("sidewalk_right", [(_box(_ROAD_X[1], 14.0, s, g, _Z0, z1), "concrete")]),
        make_object("kerb_left", [(_box(-7.40, _ROAD_X[0], s, g, _Z0, z1), "concrete")]),
        make_object("grass_verge_left", [(_box(-8.75, -7.40, s, g, _Z0, z1), "grass")]),
        make_object("sidewalk_left", [(_box(-16.0, -8.75, s, g, _Z0, z1), "concrete")]),
    ]


# ----------------------------------------------------------------------- buildings

# (length along z [m], height [m], setback from the facade line [m]) per block
_RIGHT_BLOCKS = (
    (20, 12, 0.0),
    (16, 18, 0.6),
    (24, 9, 0.0),
    (18, 24, 0.3),
    (22, 15, 0.0),
    (14, 21, 0.8),
    (26, 12, 0.0),
    (20, 27, 0.4),
    (25, 15, 0.0),
)
_LEFT_BLOCKS = (
    (18, 15, 0.0),
    (22, 21, 0.5),
    (15, 12, 0.0),
    (25, 18, 0.0),
    (20, 9, 0.7),
    (17, 24, 0.0),
    (23, 15, 0.3),
    (21, 30, 0.0),
    (26, 12, 0.0),
)


def _windows(facade_x: float, side: float, z0: float, z1: float, top_y: float) -> trimesh.Trimesh:
    """Glass panes 3 cm in front of a facade at x = ``facade_x`` (``side`` = +1 right);
    about a fifth of the facade, as in a typical urban block."""
    rects = []
    ground = SIDEWALK_Y_M
    n_shop = max(1, int((z1 - z0) // 5.0))  # ground floor: 2 m x 2 m shop windows every ~5 m
    pitch = (z1 - z0) / n_shop
    for k in range(n_shop):
        zc = z0 + (k + 0.5) * pitch
        rects.append((ground - 2.5, ground - 0.5, zc - 1.0, zc + 1.0))
    floor = 1
    while ground - 3.0 * floor - 2.5 > top_y + 0.5:  # upper floors: 1.2 m x 1.5 m every ~3 m
        y_sill = ground - 3.0 * floor - 0.9
        n_win = max(1, int((z1 - z0) // 3.0))
        pitch = (z1 - z0) / n_win
        for k in range(n_win):
            zc = z0 + (k + 0.5) * pitch
            rects.append((y_sill - 1.5, y_sill, zc - 0.6, zc + 0.6))
        floor += 1
    return _panes(rects, 0, facade_x - side * 0.03)


def _building_objects() -> list[SceneObject[trimesh.Trimesh]]:
    objects = []
    for side, blocks, facade, far in (
        (+1, _RIGHT_BLOCKS, _RIGHT_FACADE_X, 30.0),
        (-1, _LEFT_BLOCKS, _LEFT_FACADE_X, -30.0),
    ):
        z = 0.0
        for k, (length, height, setback) in enumerate(blocks):
            z0, z1 = (_Z0, z + length) if k == 0 else (z, z + length)
            z1 = min(z1, STREET_END_Z_M)
            fx = facade + side * setback
            top = SIDEWALK_Y_M - height
            body = _box(min(fx, far), max(fx, far), top, SIDEWALK_Y_M, z0, z1)
            glass = _windows(fx, side, z0 + 0.5, z1 - 0.5, top)
            label = "right" if side > 0 else "left"
            objects.append(
                make_object(f"building_{label}_{k}", [(body, "concrete"), (glass, "glass")])
            )
            z += length
    # the building that closes the street, 20 m above the road, facade at z = 185 m
    top = ROAD_Y_M - 20.0
    body = _box(-40.0, 40.0, top, ROAD_Y_M, STREET_END_Z_M, STREET_END_Z_M + 10.0)
    rects = []
    for floor in range(1, 6):
        y_sill = SIDEWALK_Y_M - 3.0 * floor - 0.9
        for k in range(-6, 6):
            xc = -1.5 + 3.0 * k
            rects.append((xc - 0.6, xc + 0.6, y_sill - 1.5, y_sill))
    glass = _panes(rects, 2, STREET_END_Z_M - 0.03)
    objects.append(make_object("building_end_185m", [(body, "concrete"), (glass, "glass")]))
    return objects


# ---------------------------------------------------------------------------- cars


def _cabin(x: float, z: float, ground: float) -> trimesh.Trimesh:
    """The greenhouse: a hexahedron with inclined windscreen, rear window and sides."""
    hb, ht = 0.95, 1.45  # bottom and roof height above ground [m]
    zc = z - 0.2
    bottom = [
        (x - 0.82, zc - 1.3),
        (x + 0.82, zc - 1.3),
        (x + 0.82, zc + 1.3),
        (x - 0.82, zc + 1.3),
    ]
    top = [
        (x - 0.68, zc - 0.75),
        (x + 0.68, zc - 0.75),
        (x + 0.68, zc + 0.55),
        (x - 0.68, zc + 0.55),
    ]
    v = [(px, ground - hb, pz) for px, pz in bottom] + [(px, ground - ht, pz) for px, pz in top]
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
    return trimesh.Trimesh(vertices=np.array(v, dtype=np.float64), faces=faces, process=False)


def _car(
    name: str, paint: str, x: float, z: float, ground: float = ROAD_Y_M
) -> SceneObject[trimesh.Trimesh]:
    """A 4.5 m x 1.8 m x 1.45 m car centred on (x, z): body, cabin (glass sides), tyres."""
    body = _box(x - 0.9, x + 0.9, ground - 0.95, ground - 0.30, z - 2.25, z + 2.25)
    cabin = _cabin(x, z, ground)
    roof = np.abs(cabin.face_normals[:, 1]) > 0.7
    # with append=True, submesh returns one mesh
    roof_mesh = cast(trimesh.Trimesh, cabin.submesh([np.flatnonzero(roof)], append=True))
    glass_mesh = cast(trimesh.Trimesh, cabin.submesh([np.flatnonzero(~roof)], append=True))
    # tyres stand 1 cm proud of the body's sides: outer faces in the sides' plane
    # (x +- 0.9 m) left Embree to choose per ray by float32 rounding (z-fighting)
    wheels = [
        _wheel(x + sx * 0.80, ground - 0.32, z + sz * 1.4) for sx in (-1, 1) for sz in (-1, 1)
    ]
    # tyres: carbon-black rubber, ~0.05 at 840 nm like the carbon-black paint
    return make_object(
        name,
        [(body, paint), (roof_mesh, paint), (glass_mesh, "glass")]
        + [(w, "car_paint_black") for w in wheels],
    )


def _truck(name: str, x: float, z_rear: float) -> SceneObject[trimesh.Trimesh]:
    """A 10 m box truck, 2.5 m wide: white cargo box (3.8 m high), red cab in front."""
    g = ROAD_Y_M
    cargo = _box(x - 1.25, x + 1.25, g - 3.8, g - 0.9, z_rear, z_rear + 7.2)
    chassis = _box(x - 1.1, x + 1.1, g - 0.9, g - 0.5, z_rear + 0.2, z_rear + 10.0)
    cab = _box(x - 1.2, x + 1.2, g - 3.0, g - 0.9, z_rear + 7.5, z_rear + 10.0)
    windscreen = _box(x - 1.05, x + 1.05, g - 2.8, g - 1.9, z_rear + 10.0, z_rear + 10.02)
    wheels = [
        _wheel(x + sx * 1.05, g - 0.5, z_rear + zw) for sx in (-1, 1) for zw in (1.2, 2.6, 8.7)
    ]
    return make_object(
        name,
        [
            (cargo, "car_paint_white"),
            (chassis, "steel"),
            (cab, "car_paint_red"),
            (windscreen, "glass"),
        ]
        + [(w, "car_paint_black") for w in wheels],
    )


# (paint colour, x [m], z [m], parked?)
_CARS = (
    ("silver", 6.25, 14.0, True),
    ("black", 6.25, 20.5, True),
    ("white", 6.25, 27.0, True),
    ("red", 6.25, 49.0, True),
    ("silver", 6.25, 55.5, True),
    ("black", 6.25, 85.0, True),
    ("white", 6.25, 120.0, True),
    ("red", -6.25, 16.0, True),
    ("white", -6.25, 33.0, True),
    ("black", -6.25, 62.0, True),
    ("silver", -6.25, 95.0, True),
    ("silver", -6.25, 140.0, True),
    ("silver", 3.5, 38.0, False),
    ("black", 3.5, 60.0, False),
    ("white", 3.5, 125.0, False),
    ("white", -3.5, 20.0, False),
    ("red", -3.5, 45.0, False),
    ("black", -3.5, 105.0, False),
)


def _vehicle_objects() -> list[SceneObject[trimesh.Trimesh]]:
    objects = []
    for colour, x, z, parked in _CARS:
        state = "parked" if parked else "moving"
        objects.append(_car(f"car_{colour}_{state}_{z:.0f}m", f"car_paint_{colour}", x, z))
    objects.append(_truck("truck_148m", 0.0, 148.0))
    return objects


# ----------------------------------------------------------------------- people


def _pedestrian(
    name: str, x: float, z: float, ground: float = SIDEWALK_Y_M
) -> SceneObject[trimesh.Trimesh]:
    """A 1.75 m person facing -z: denim legs, cotton torso, skin arms and head."""
    g = ground
    legs = [_box(x + dx - 0.08, x + dx + 0.08, g - 0.85, g, z - 0.1, z + 0.1) for dx in (-0.1, 0.1)]
    torso = _box(x - 0.22, x + 0.22, g - 1.45, g - 0.85, z - 0.13, z + 0.13)
    arms = [
        _box(x + dx - 0.05, x + dx + 0.05, g - 1.42, g - 0.8, z - 0.06, z + 0.06)
        for dx in (-0.28, 0.28)
    ]
    head = _sphere(x, g - 1.63, z, 0.12)
    return make_object(
        name,
        [(m, "denim") for m in legs]
        + [(torso, "cotton")]
        + [(m, "skin") for m in arms]
        + [(head, "skin")],
    )


_PEDESTRIANS = (
    (8.5, 18.0, SIDEWALK_Y_M),
    (8.0, 36.0, SIDEWALK_Y_M),
    (9.5, 66.0, SIDEWALK_Y_M),
    (-10.0, 25.0, SIDEWALK_Y_M),
    (-9.5, 52.0, SIDEWALK_Y_M),
    (-4.5, 41.5, ROAD_Y_M),
)  # the last one is on the zebra crossing


def _people_objects() -> list[SceneObject[trimesh.Trimesh]]:
    return [_pedestrian(f"pedestrian_{z:.0f}m", x, z, g) for x, z, g in _PEDESTRIANS]


# --------------------------------------------------------------- trees, poles, signs


def _tree(name: str, x: float, z: float, crown_m: float) -> SceneObject[trimesh.Trimesh]:
    # No bark row in the materials table: the trunk uses vegetation (bark is ~0.3-0.5 at 840 nm)
    trunk = _vertical_cylinder(x, z, SIDEWALK_Y_M, 3.2, 0.15)
    crown = _sphere(x, SIDEWALK_Y_M - 3.0 - crown_m * 0.8, z, crown_m)
    return make_object(name, [(trunk, "vegetation"), (crown, "vegetation")])


def _street_light(
    name: str, x: float, z: float, towards_road: float
) -> SceneObject[trimesh.Trimesh]:
    pole = _vertical_cylinder(x, z, SIDEWALK_Y_M, 8.0, 0.09)
    y = SIDEWALK_Y_M - 8.0
    x_end = x + towards_road * 1.6
    arm = _box(min(x, x_end), max(x, x_end), y - 0.08, y, z - 0.05, z + 0.05)
    x_head = x_end - towards_road * 0.6
    head = _box(min(x_end, x_head), max(x_end, x_head), y, y + 0.15, z - 0.15, z + 0.15)
    return make_object(name, [(pole, "steel"), (arm, "steel"), (head, "aluminium")])


def _sign(name: str, x: float, z: float) -> SceneObject[trimesh.Trimesh]:
    """A 0.8 m square retroreflective sign facing the sensor (-z), 2.0-2.8 m high."""
    g = SIDEWALK_Y_M
    pole = _vertical_cylinder(x, z + 0.03, g, 2.8, 0.04, sections=8)
    plate = _box(x - 0.4, x + 0.4, g - 2.8, g - 2.0, z - 0.01, z + 0.01)
    front = plate.face_normals[:, 2] < -0.9
    face = cast(trimesh.Trimesh, plate.submesh([np.flatnonzero(front)], append=True))
    rest = cast(trimesh.Trimesh, plate.submesh([np.flatnonzero(~front)], append=True))
    return make_object(
        name, [(pole, "aluminium"), (face, "retroreflective_sign"), (rest, "aluminium")]
    )


def _furniture_objects() -> list[SceneObject[trimesh.Trimesh]]:
    objects = []
    for k, z in enumerate((12.0, 27.0, 42.0, 57.0, 72.0, 87.0, 102.0, 117.0, 132.0)):
        objects.append(_tree(f"tree_left_{z:.0f}m", -8.1, z, 2.0 + 0.2 * (k % 3)))
    for k, z in enumerate((24.0, 52.0, 80.0, 110.0, 160.0)):
        objects.append(_tree(f"tree_right_{z:.0f}m", 8.0, z, 1.7 + 0.2 * (k % 2)))
    for z0, z1 in ((2.0, 18.0), (60.0, 78.0), (112.0, 131.0)):  # hedges before the facades
        hedge = _box(
            _RIGHT_FACADE_X - 0.8, _RIGHT_FACADE_X, SIDEWALK_Y_M - 1.1, SIDEWALK_Y_M, z0, z1
        )
        objects.append(make_object(f"hedge_right_{z0:.0f}m", [(hedge, "vegetation")]))
    for z in (15.0, 45.0, 75.0, 105.0, 135.0, 165.0):
        objects.append(_street_light(f"street_light_right_{z:.0f}m", 7.7, z, -1.0))
    for z in (30.0, 65.0, 95.0, 125.0):
        objects.append(_street_light(f"street_light_left_{z:.0f}m", -7.9, z, +1.0))
    objects.append(_sign("sign_32m", 7.8, 32.0))
    objects.append(_sign("sign_96m", 7.8, 96.0))
    return objects


def build_street() -> list[SceneObject[trimesh.Trimesh]]:
    """All objects of the ``street`` scene (deterministic: no randomness)."""
    return (
        _road_objects()
        + _roadside_objects()
        + _building_objects()
        + _vehicle_objects()
        + _people_objects()
        + _furniture_objects()
    )
