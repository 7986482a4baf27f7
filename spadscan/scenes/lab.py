"""The built-in ``lab`` scene: the paper's Fig. 6 objects in front of the galvo scanner.

Frame (``docs/scenes.md``): metres, origin at the exit pupil, +x right, +y
down, +z forward; the galvo raster of the ``lab`` preset (30 x 20 degrees)
is centred on +z. Four 0.25 m square plates of different reflectivity stand
at 1.5-4.5 m on steel stands on a concrete floor (y = +0.8: the scanner
sits 0.8 m above it), each turned to face the exit pupil, in front of a
concrete back wall at z = 5 m that fills the whole raster (a corner ray of
the raster, 15 and 10 degrees off axis, meets it at 5.26 m): every scan ray
hits something within 5.5 m.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from raycast.scene import SceneObject
from spadscan.scenes._common import make_object

__all__ = ["build_lab", "LAB_TARGETS", "FLOOR_Y_M", "WALL_Z_M"]

FLOOR_Y_M = 0.8  # floor plane (y down): the scanner is 0.8 m above it
WALL_Z_M = 5.0  # back wall
PLATE_M = 0.25  # side of the square target plates

# (name, material, distance of the plate centre from the pupil [m], azimuth [deg], elevation [deg])
LAB_TARGETS = (
    ("white_target_1.5m", "white_target", 1.5, -9.5, 1.0),
    ("grey_target_2.5m", "grey_target", 2.5, -1.5, -1.0),
    ("black_target_3.5m", "black_target", 3.5, 4.5, 1.0),
    ("aluminium_plate_4.5m", "aluminium", 4.5, 10.5, -1.0),
)


def _direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector at azimuth (towards +x) and elevation (upwards, i.e. towards -y)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.cos(e) * math.sin(a), -math.sin(e), math.cos(e) * math.cos(a)])


def _plate(centre: np.ndarray, size_m: float, thickness_m: float = 0.01) -> trimesh.Trimesh:
    """A square plate centred on ``centre`` whose face normal points at the origin."""
    n = -centre / np.linalg.norm(centre)  # towards the pupil
    e1 = np.cross([0.0, 1.0, 0.0], n)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    transform = np.eye(4)
    transform[:3, 0], transform[:3, 1], transform[:3, 2] = e1, e2, n
    transform[:3, 3] = centre - 0.5 * thickness_m * n  # front face through the centre
    return trimesh.creation.box(extents=(size_m, size_m, thickness_m), transform=transform)


def _stand(x: float, z: float, y_top: float) -> trimesh.Trimesh:
    """A 2.5 cm steel rod from the plate down to the floor."""
    height = FLOOR_Y_M - y_top
    rot = trimesh.transformations.rotation_matrix(math.pi / 2, (1, 0, 0))
    move = trimesh.transformations.translation_matrix((x, y_top + height / 2, z))
    return trimesh.creation.cylinder(
        radius=0.0125, height=height, sections=12, transform=move @ rot
    )


def build_lab() -> list[SceneObject[trimesh.Trimesh]]:
    """Back wall, floor and the four targets of the ``lab`` scene."""
    objects = []
    for name, material, distance, az, el in LAB_TARGETS:
        centre = distance * _direction(az, el)
        plate = _plate(centre, PLATE_M)
        bottom = float(plate.vertices[:, 1].max())  # lowest point of the plate (y down)
        back = centre + 0.03 * centre / distance  # behind the plate, hidden by it
        objects.append(make_object(name, [(plate, material)]))
        objects.append(
            make_object(f"stand_{name}", [(_stand(back[0], back[2], bottom - 0.05), "steel")])
        )
    wall = trimesh.creation.box(
        extents=(6.0, 4.0, 0.1),
        transform=trimesh.transformations.translation_matrix(
            (0.0, FLOOR_Y_M - 2.0, WALL_Z_M + 0.05)
        ),
    )
    floor = trimesh.creation.box(
        extents=(6.0, 0.05, WALL_Z_M + 1.0),
        transform=trimesh.transformations.translation_matrix(
            (0.0, FLOOR_Y_M + 0.025, (WALL_Z_M - 1.0) / 2)
        ),
    )
    objects.append(make_object("back_wall_5m", [(wall, "concrete")]))
    objects.append(make_object("floor", [(floor, "concrete")]))
    return objects
