"""Tests of spadscan.scenes: built-in scenes, mesh files with TOML mappings, Virtual KITTI frames.

Geometry is checked against closed forms: the road plane y = 1.6 m of the
street, the planar z-depth of a Virtual KITTI PNG back-projected with its
intrinsics (a ray through a pixel centre meets the surface at the PNG's
depth; between pixels, at the plane the PNG samples, within its 1 cm
quantisation).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from optics.materials import MATERIALS
from raycast.scene import Scene
from spadbase.errors import SceneError
from spadscan.scenes import SCENES, SceneBundle, brdf_of, load_scene, load_vkitti

STREET_FOV_DEG = (96.0, 15.0)  # automotive preset: azimuth x elevation
LAB_FOV_DEG = (30.0, 20.0)  # lab preset galvo raster


def _directions(az_deg: np.ndarray, el_deg: np.ndarray) -> np.ndarray:
    """Unit rays at azimuth (towards +x) and elevation (upwards = towards -y)."""
    a, e = np.deg2rad(az_deg), np.deg2rad(el_deg)
    return np.stack([np.cos(e) * np.sin(a), -np.sin(e), np.cos(e) * np.cos(a)], axis=-1)


def _grid(fov: tuple[float, float], step: float) -> tuple[np.ndarray, np.ndarray]:
    az = np.arange(-fov[0] / 2 + step / 2, fov[0] / 2, step)
    el = np.arange(-fov[1] / 2 + step / 2, fov[1] / 2, step)
    a, e = np.meshgrid(az, el)
    return a.ravel(), e.ravel()


def _cast(bundle: SceneBundle, d: np.ndarray):
    return bundle.scene.intersect(np.zeros_like(d), np.ascontiguousarray(d))


def _one_line_error(excinfo: pytest.ExceptionInfo, *fragments: str) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg and msg
    for f in fragments:
        assert f in msg, (f, msg)
    return msg


@pytest.fixture(scope="module")
def street() -> SceneBundle:
    return load_scene("street")


# ------------------------------------------------------------------ catalogue basics


def test_catalogue_names_and_brdf_of() -> None:
    assert SCENES == ("street", "lab")
    sign = brdf_of("retroreflective_sign")
    assert sign.retro == MATERIALS["retroreflective_sign"].specular and sign.specular == 0
    assert brdf_of("glass").is_mirror
    assert brdf_of("white_target").reflectivity == pytest.approx(0.99)
    assert brdf_of("grey_target").diffuse == pytest.approx(0.5)
    with pytest.raises(SceneError) as e:
        brdf_of("unobtainium")
    _one_line_error(e, "'unobtainium'", "asphalt")


def test_load_scene_rejects_unknown_spec(tmp_path: Path) -> None:
    with pytest.raises(SceneError) as e:
        load_scene("motorway")
    _one_line_error(e, "'motorway'", "street, lab")
    odd = tmp_path / "scene.xyz"
    odd.write_text("1 2 3\n")
    with pytest.raises(SceneError) as e:
        load_scene(odd)
    _one_line_error(e, "scene.xyz", ".xyz")
    with pytest.raises(SceneError):
        load_scene("street", threads=-1)


# ------------------------------------------------------------------------- street


def test_street_is_deterministic(street: SceneBundle) -> None:
    def digest(b: SceneBundle) -> tuple[int, str]:
        h = hashlib.sha256()
        for o in b.scene.objects:
            h.update(np.ascontiguousarray(o.mesh.vertices, dtype=np.float64).tobytes())
            h.update(np.ascontiguousarray(o.mesh.faces, dtype=np.int64).tobytes())
            h.update(repr(o.material).encode())
        return int(b.scene.face_offset[-1]), h.hexdigest()

    again = load_scene("street", threads=2)
    assert digest(again) == digest(street)
    assert again.object_names == street.object_names
    assert street.name == "street" and street.source == "built-in"
    assert 2_000 <= digest(street)[0] <= 100_000
    assert len(set(street.object_names)) == len(street.object_names)


def _coplanar_overlaps(bundle: SceneBundle) -> np.ndarray:
    """Centroids of faces lying in another face of another material, same plane.

    Two such faces are the same surface to the ray tracer: which one a ray meets
    is decided by float32 rounding in Embree (z-fighting), ray by ray.
    """
    scene = bundle.scene
    tri = np.concatenate([np.asarray(o.mesh.triangles, np.float64) for o in scene.objects])
    mat = scene.face_property("material", np.arange(len(tri)))
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1)[:, None]
    n *= np.sign(n[np.arange(len(n)), np.argmax(np.abs(n), axis=1)])[:, None]
    plane = np.round(np.c_[n * 1e4, np.einsum("ij,ij->i", n, tri[:, 0]) * 1e3]).astype(np.int64)
    _, group = np.unique(plane, axis=0, return_inverse=True)
    group = group.ravel()
    found = []
    for g in np.flatnonzero(np.bincount(group) > 1):
        idx = np.flatnonzero(group == g)
        if len(set(mat[idx])) < 2:
            continue
        drop = np.argmax(np.abs(n[idx[0]]))
        uv = tri[idx][:, :, [k for k in range(3) if k != drop]]  # (m, 3, 2)
        c = uv.mean(axis=1)  # (m, 2) centroids
        a, b = uv[None, :, [0, 1, 2]], uv[None, :, [1, 2, 0]]  # edges of every face
        p = c[:, None, None, :]
        side = (b[..., 0] - a[..., 0]) * (p[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
            p[..., 0] - a[..., 0]
        )  # (m faces' centroids, m faces, 3 edges)
        inside = (side > 1e-12).all(axis=2) | (side < -1e-12).all(axis=2)
        inside &= mat[idx][:, None] != mat[idx][None, :]
        found.extend(tri[idx[np.flatnonzero(inside.any(axis=1))]].mean(axis=1))
    return np.array(found).reshape(-1, 3)


def test_street_has_no_coplanar_faces_in_view(street: SceneBundle) -> None:
    # a tyre's outer face in the plane of its car's side was the case (s23): in
    # view of the sensor, no point of the street may be two materials at once
    points = _coplanar_overlaps(street)
    assert len(points)  # resting contacts (a trunk's base on the verge) are there
    dist = np.linalg.norm(points, axis=1)
    h = _cast(street, points / dist[:, None])
    seen = h.hit & (h.t > dist - 1e-4)  # nothing in front of the point
    assert not seen.any(), points[seen][:5]


def test_street_road_hits_at_closed_form_range(street: SceneBundle) -> None:
    az, el = _grid(STREET_FOV_DEG, 0.5)
    below = el < 0
    az, el = az[below], el[below]
    d = _directions(az, el)
    h = _cast(street, d)
    names = np.array(street.object_names, dtype=object)
    assert h.hit.all()  # below the horizon everything lands on something
    # object ids map back to names, objects and per-face materials
    for i in np.unique(h.object_id):
        assert street.scene.objects[i].name == names[i]
    on_road = np.isin(names[h.object_id], ["road", "road_markings"])
    assert on_road.sum() > 500
    t_road = 1.6 / d[on_road, 1]  # the plane y = +1.6 along each ray
    assert np.allclose(h.t[on_road], t_road, rtol=1e-9, atol=1e-9)
    assert np.allclose(h.point[on_road, 1], 1.6, atol=1e-9)
    mats = street.scene.face_property("material", h.face)
    assert set(mats[on_road]) == {"asphalt", "road_marking"}
    # straight ahead the sensor's lane is free up to the truck: the road at 1.6 / tan(el)
    ahead = (az == 0.25) & (el <= -1.0)
    assert ahead.sum() >= 13 and on_road[ahead].all()
    forward = h.point[ahead, 2] / np.cos(np.deg2rad(0.25))
    assert np.allclose(forward, 1.6 / np.tan(np.deg2rad(-el[ahead])), rtol=1e-9)


def test_street_holds_the_materials_and_ranges_the_scan_needs(street: SceneBundle) -> None:
    az, el = _grid(STREET_FOV_DEG, 0.5)
    d = _directions(az, el)
    h = _cast(street, d)
    names = np.array(street.object_names, dtype=object)[h.object_id]
    mats = street.scene.face_property("material", h.face)
    required = {
        "asphalt",
        "road_marking",
        "concrete",
        "glass",
        "car_paint_white",
        "car_paint_black",
        "car_paint_red",
        "car_paint_silver",
        "skin",
        "cotton",
        "denim",
        "vegetation",
        "grass",
        "steel",
        "aluminium",
        "retroreflective_sign",
    }
    assert required <= set(mats[h.hit])
    # misses are open sky, above the horizon only; nothing is hit beyond 190 m
    assert h.hit[el < 0].all() and (~h.hit).any() and (el[~h.hit] > 0).all()
    assert h.t[h.hit].max() < 190.0
    black_car = np.array([n.startswith("car_black") for n in names]) & (mats == "car_paint_black")
    assert black_car.sum() >= 20
    assert (h.t[black_car] > 100).any()  # a black car beyond 100 m
    vehicles = np.array([n.startswith(("car_", "truck")) for n in names])
    assert ((h.t > 140) & (h.t < 160) & vehicles).sum() >= 4  # the truck near 150 m
    assert ((h.t > 100) & (h.t < 150) & vehicles).sum() >= 4
    for prefix in ("pedestrian_", "tree_", "street_light_", "sign_", "building_"):
        assert any(n.startswith(prefix) for n in names[h.hit]), prefix


# ---------------------------------------------------------------------------- lab


def test_lab_targets_reflectivity_range_and_back_wall() -> None:
    lab = load_scene("lab")
    objects = dict(zip(lab.object_names, lab.scene.objects, strict=True))
    expected = {"white_target": 0.99, "grey_target": 0.50, "black_target": 0.10, "aluminium": 0.85}
    from spadscan.scenes.lab import LAB_TARGETS

    for name, material, distance, az, el in LAB_TARGETS:
        o = objects[name]
        assert o.material == material and o.brdf.reflectivity == pytest.approx(expected[material])
        assert 1.0 <= distance <= 5.0
        h = _cast(lab, _directions(np.array([az]), np.array([el])))
        assert lab.object_names[h.object_id[0]] == name
        assert h.t[0] == pytest.approx(distance, abs=1e-9)  # plate faces the pupil
    assert objects["aluminium_plate_4.5m"].brdf.specular > 0.5  # the specular one
    az, el = _grid(LAB_FOV_DEG, 0.5)
    h = _cast(lab, _directions(az, el))
    assert h.hit.all() and h.t.max() < 5.5 and h.t.min() > 1.0
    hit_names = {lab.object_names[i] for i in h.object_id}
    assert {t[0] for t in LAB_TARGETS} | {"back_wall_5m", "floor"} <= hit_names


# ---------------------------------------------------------------- mesh files + TOML


def _two_part_scene() -> trimesh.Scene:
    body = trimesh.creation.box((2.0, 1.0, 1.0))
    body.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(name="Paint", baseColorFactor=[200, 0, 0, 255])
    )
    windows = trimesh.creation.box((1.0, 0.5, 0.2))
    windows.apply_translation((3.0, 0.0, 0.0))
    windows.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(
            name="Glazing",  # OBJ export merges
            baseColorFactor=[0, 0, 90, 128],
        )
    )  # equal ones
    s = trimesh.Scene()
    s.add_geometry(body, geom_name="BodyMesh", node_name="Body")
    s.add_geometry(windows, geom_name="WindowsMesh", node_name="Windows")
    return s


def test_glb_with_toml_maps_node_names_and_applies_the_transform(tmp_path: Path) -> None:
    _two_part_scene().export(tmp_path / "car.glb")
    toml = tmp_path / "car_scene.toml"
    toml.write_text(
        'mesh = "car.glb"\n[materials]\nBody = "car_paint_red"\n'
        'Windows = "glass"\n[transform]\ntranslation_m = [0, 0, 10]\n'
    )
    b = load_scene(toml)
    assert b.name == "car_scene" and b.source == str(toml.resolve())
    assert sorted(b.object_names) == ["Body", "Windows"]
    mats = {n: o.material for n, o in zip(b.object_names, b.scene.objects, strict=True)}
    assert mats == {"Body": "car_paint_red", "Windows": "glass"}
    d = np.array([[0.0, 0.0, 1.0], [3.0, 0.0, 9.9]])
    h = _cast(b, d / np.linalg.norm(d, axis=1, keepdims=True))
    assert np.array(b.object_names)[h.object_id].tolist() == ["Body", "Windows"]
    assert h.t[0] == pytest.approx(9.5, abs=1e-9)  # front face of the 1 m box at z = 10
    # a rotation about y by 180 degrees sends the windows to x = -3
    toml.write_text(
        'mesh = "car.glb"\ndefault = "concrete"\n[materials]\nWindows = "glass"\n'
        "[transform]\nrotation_deg = [0, 180, 0]\ntranslation_m = [0, 0, 10]\n"
    )
    b = load_scene(toml)
    mats = {n: o.material for n, o in zip(b.object_names, b.scene.objects, strict=True)}
    assert mats == {"Body": "concrete", "Windows": "glass"}
    win = b.scene.objects[b.object_names.index("Windows")].mesh
    x = np.asarray(win.vertices)[:, 0]  # what a scene's mesh has: TriangleMesh
    assert [x.min(), x.max()] == pytest.approx([-3.5, -2.5])


def test_obj_parts_map_by_material_name_and_bare_meshes(tmp_path: Path) -> None:
    _two_part_scene().export(tmp_path / "car.obj")
    (tmp_path / "car.toml").write_text(
        'mesh = "car.obj"\n[materials]\nPaint = "car_paint_black"\nGlazing = "glass"\n'
    )
    b = load_scene(tmp_path / "car.obj")  # bare mesh: its sibling car.toml maps it
    assert b.name == "car"
    mats = sorted(o.material for o in b.scene.objects)
    assert mats == ["car_paint_black", "glass"]
    assert sum(len(o.mesh.faces) for o in b.scene.objects) == 24
    # a PLY whose single part is named after a material needs no mapping
    trimesh.creation.box((1, 1, 1)).export(tmp_path / "asphalt.ply")
    b = load_scene(tmp_path / "asphalt.ply")
    assert b.object_names == ("asphalt.ply",) and b.scene.objects[0].material == "asphalt"


def test_mesh_and_toml_errors_are_one_line_and_name_the_problem(tmp_path: Path) -> None:
    _two_part_scene().export(tmp_path / "car.glb")

    def fails(text: str, *fragments: str, name: str = "s.toml") -> None:
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(SceneError) as e:
            load_scene(path)
        _one_line_error(e, *fragments)

    with pytest.raises(SceneError) as e:
        load_scene(tmp_path / "missing.toml")
    _one_line_error(e, "missing.toml")
    fails('mesh = "car.glb"\n[materials\n', "s.toml", "does not parse")
    fails('mesh = "nothere.glb"\n', "nothere.glb", "does not exist", "s.toml")
    fails('mesh = "car.glb"\n[materials]\nBody = "glass"\n', "'Windows'", "no material", "s.toml")
    fails(
        'mesh = "car.glb"\n[materials]\nBody = "unobtainium"\n', "Body", "'unobtainium'", "s.toml"
    )
    fails('mesh = "car.glb"\ndefault = "plastic"\n', "default", "'plastic'")
    fails('mesh = "car.glb"\ncolour = "red"\n', "'colour'", "s.toml")
    fails('mesh = "car.glb"\n[transform]\nrotation_deg = [1, 2]\n', "transform.rotation_deg")
    fails("materials = {}\n", "s.toml", "mesh")
    (tmp_path / "broken.glb").write_bytes(b"glTF this is not a binary glTF file")
    fails('mesh = "broken.glb"\ndefault = "concrete"\n', "broken.glb", "does not parse")
    (tmp_path / "empty.obj").write_text("# no faces\nv 0 0 0\n")
    fails('mesh = "empty.obj"\ndefault = "concrete"\n', "empty.obj", "no triangles")
    # a bare mesh without a sibling TOML whose part names are not materials
    with pytest.raises(SceneError) as e:
        load_scene(tmp_path / "car.glb")
    _one_line_error(e, "car.glb", "no material", "car.toml")


# --------------------------------------------------------------------- Virtual KITTI

_COLOURS = {
    "Sky": (90, 200, 255),
    "Road": (100, 60, 100),
    "Building": (140, 140, 140),
    "Car": (255, 127, 80),
}
_F, _CX, _CY, _H_CAM = 20.0, 19.5, 5.5, 1.6  # small test camera: 40 x 12 pixels


def _write_png(path: Path, a: np.ndarray) -> None:
    import OpenImageIO as oiio

    path.parent.mkdir(parents=True, exist_ok=True)
    a = np.ascontiguousarray(a if a.ndim == 3 else a[..., None])
    fmt = oiio.UINT16 if a.dtype == np.uint16 else oiio.UINT8
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], fmt))
    assert out.write_image(a)
    out.close()


def _small_frame() -> tuple[np.ndarray, np.ndarray]:
    """40 x 12 frame: road plane 1.6 m below the camera, a building at 30 m above the horizon
    on the left, a box car face at 10 m in front of it, sky elsewhere."""
    v, u = np.mgrid[0:12, 0:40]
    depth = np.full((12, 40), 65535, np.uint16)
    cls = np.empty((12, 40, 3), np.uint8)
    cls[:] = _COLOURS["Sky"]
    road = v > _CY
    depth[road] = np.round(100 * _F * _H_CAM / (v[road] - _CY))
    cls[road] = _COLOURS["Road"]
    building = (v < _CY) & (u < 25)
    depth[building], cls[building] = 3000, _COLOURS["Building"]
    car = (v >= 3) & (v <= 8) & (u >= 20) & (u <= 29)
    depth[car], cls[car] = 1000, _COLOURS["Car"]
    return depth, cls


def _colors_txt(colours: dict[str, tuple[int, int, int]], header: str) -> str:
    return header + "\n" + "".join(f"{k} {r} {g} {b}\n" for k, (r, g, b) in colours.items())


def _write_vkitti2(
    root: Path, depth: np.ndarray, cls: np.ndarray, *, tree: bool, frame: int = 0
) -> Path:
    if tree:
        _write_png(root / "frames/depth/Camera_0" / f"depth_{frame:05d}.png", depth)
        _write_png(root / "frames/classSegmentation/Camera_0" / f"classgt_{frame:05d}.png", cls)
    else:
        _write_png(root / f"depth_{frame:05d}.png", depth)
        _write_png(root / f"classgt_{frame:05d}.png", cls)
    (root / "colors.txt").write_text(_colors_txt(_COLOURS, "Category r g b"))
    (root / "intrinsic.txt").write_text(
        "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]\n"
        + "".join(f"{frame} {c} {_F} {_F} {_CX} {_CY}\n" for c in (0, 1))
    )
    return root


def _interior(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 8 neighbours share the mask (all triangles around them are kept)."""
    m = mask.copy()
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            m[1:-1, 1:-1] &= mask[1 + dv : mask.shape[0] - 1 + dv, 1 + du : mask.shape[1] - 1 + du]
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = False
    return m


_NUDGE_PX = 1e-4  # a ray exactly through a mesh vertex may slip between the float32 triangles


def _pixel_rays(
    u: np.ndarray, v: np.ndarray, fx: float, fy: float, cx: float, cy: float
) -> np.ndarray:
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=float)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _check_depth_mesh(
    b: SceneBundle,
    depth: np.ndarray,
    cls: np.ndarray,
    intr: tuple[float, float, float, float],
    stride: int,
    expect: dict[str, str],
) -> None:
    fx, fy, cx, cy = intr
    h_img, w_img = depth.shape
    names = np.array(b.object_names, dtype=object)
    segment = np.full(depth.shape, "?", dtype=object)
    for label, colour in _COLOURS.items():
        segment[(cls == colour).all(axis=-1)] = label
    # 1. rays through the grid's pixel centres (nudged off the vertex by 1e-4 px) meet the
    # surface at the PNG's depth: exactly on the car's face, within 3 mm on the sloping road
    vs, us = np.mgrid[0:h_img:stride, 0:w_img:stride]
    sub_seg = segment[::stride, ::stride]
    for label, atol in (("Road", 0.003), ("Car", 1e-6)):
        inner = _interior(sub_seg == label)
        assert inner.sum() >= 3, label
        u, v = us[inner] + _NUDGE_PX, vs[inner] + _NUDGE_PX
        hits = _cast(b, _pixel_rays(u, v, fx, fy, cx, cy))
        assert hits.hit.all(), label
        z_png = depth[vs[inner], us[inner]] / 100.0
        assert np.allclose(hits.point[:, 2], z_png, atol=atol), label
        assert set(names[hits.object_id]) == {label}
        mats = set(b.scene.face_property("material", hits.face))
        assert mats == {expect[label]}, label
        if label == "Road":  # and within 1 cm of the road plane's closed form
            assert np.allclose(hits.point[:, 2], fy * _H_CAM / (v - cy), atol=0.01)
    # 2. between pixel centres on the road: the closed-form plane within the 1 cm quantisation
    inner = _interior(sub_seg == "Road")  # so the quad to the lower right is all road
    u, v = us[inner] + 0.3 * stride, vs[inner] + 0.6 * stride
    hits = _cast(b, _pixel_rays(u, v, fx, fy, cx, cy))
    assert hits.hit.all() and set(names[hits.object_id]) == {"Road"}
    assert np.allclose(hits.point[:, 2], fy * _H_CAM / (v - cy), atol=0.01)
    assert np.allclose(hits.point[:, 1], _H_CAM, atol=0.01)


def test_vkitti2_flat_and_tree_layouts_back_project_the_depth(tmp_path: Path) -> None:
    depth, cls = _small_frame()
    intr = (_F, _F, _CX, _CY)
    expect = {"Road": "asphalt", "Car": "car_paint_silver", "Building": "concrete"}
    flat = _write_vkitti2(tmp_path / "flat", depth, cls, tree=False)
    b = load_scene(flat)  # a folder: the lowest frame, stride 2
    assert b.name == "flat" and b.source == str(flat.resolve())
    assert set(b.object_names) == {"Road", "Building", "Car"}  # Sky has no faces
    _check_depth_mesh(b, depth, cls, intr, 2, expect)
    b1 = load_vkitti(flat, stride=1)
    _check_depth_mesh(b1, depth, cls, intr, 1, expect)
    tree = tmp_path / "Scene01" / "clone"
    nearer = np.where(depth == 1000, 800, depth).astype(np.uint16)  # the car 2 m nearer
    _write_vkitti2(tree, nearer, cls, tree=True, frame=9)
    _write_vkitti2(tree, depth, cls, tree=True, frame=7)  # intrinsic.txt: frame 7 only
    b = load_vkitti(tree, stride=1)  # the lowest frame number: 7
    _check_depth_mesh(b, depth, cls, intr, 1, expect)
    png = tree / "frames/depth/Camera_0/depth_00007.png"  # the depth PNG picks its frame
    b = load_scene(png)
    assert b.name == "depth_00007"
    _check_depth_mesh(b, depth, cls, intr, 2, expect)
    with pytest.raises(SceneError) as e:  # frame 9 exists but intrinsic.txt has no line for it
        load_vkitti(tree, frame=9)
    _one_line_error(e, "intrinsic.txt", "frame 9")
    _write_vkitti2(tree, nearer, cls, tree=True, frame=9)
    _check_depth_mesh(load_vkitti(tree, frame=9, stride=1), nearer, cls, intr, 1, expect)


def test_vkitti_drops_quads_across_depth_discontinuities(tmp_path: Path) -> None:
    depth, cls = _small_frame()
    b = load_vkitti(_write_vkitti2(tmp_path, depth, cls, tree=False), stride=1)
    # between the car (10 m, columns 20-29) and the building behind it (30 m, columns < 20)
    v = np.linspace(3.0, 5.0, 41)
    u = np.linspace(19.0, 20.0, 41)
    uu, vv = np.meshgrid(u, v)
    rays = _pixel_rays(uu.ravel(), vv.ravel(), _F, _F, _CX, _CY)
    z = _cast(b, rays).point[:, 2]
    on_car, on_building = np.abs(z - 10.0) < 1e-6, np.abs(z - 30.0) < 1e-6
    assert on_car.any() and on_building.any()
    assert (on_car | on_building | np.isnan(z)).all()  # no stretched skin between them
    # without the two rules the same rays find the skin at intermediate depths
    from spadscan.scenes.vkitti import load_vkitti_objects

    objects, _ = load_vkitti_objects(
        tmp_path, stride=1, min_plane_distance_m=0.0, edge_depth_ratio=np.inf
    )
    z = Scene(tuple(objects)).intersect(np.zeros_like(rays), rays).point[:, 2]
    assert ((z > 10.5) & (z < 29.5)).sum() > 20
    # every face lies on a surface seen face-on: its plane is at least 0.5 m from the eye
    for o in b.scene.objects:
        p0 = o.mesh.triangles[:, 0]
        assert (np.abs(np.einsum("ij,ij->i", o.mesh.face_normals, p0)) >= 0.5).all()


def test_vkitti_scene_toml_overrides_materials_and_stride(tmp_path: Path) -> None:
    depth, cls = _small_frame()
    _write_vkitti2(tmp_path / "clone", depth, cls, tree=True)
    toml = tmp_path / "frame.toml"
    toml.write_text(
        'vkitti = "clone"\nframe = 0\nstride = 1\n[materials]\n'
        'Car = "car_paint_black"\nBuilding = "glass"\n'
    )
    b = load_scene(toml)
    assert b.name == "frame"
    expect = {"Road": "asphalt", "Car": "car_paint_black", "Building": "glass"}
    _check_depth_mesh(b, depth, cls, (_F, _F, _CX, _CY), 1, expect)
    toml.write_text('vkitti = "clone"\nstride = 0\n')
    with pytest.raises(SceneError) as e:
        load_scene(toml)
    _one_line_error(e, "stride", "frame.toml")
    toml.write_text('vkitti = "gone"\n')
    with pytest.raises(SceneError) as e:
        load_scene(toml)
    _one_line_error(e, "frame.toml", "'gone'", "does not exist")


def test_vkitti1_tree_with_instances_and_published_intrinsics(tmp_path: Path) -> None:
    """A full 1242 x 375 VKITTI 1 frame: no intrinsics file, Car:<id> instances."""
    fx, fy, cx, cy = 725.0, 725.0, 620.5, 187.0
    v, u = np.mgrid[0:375, 0:1242]
    colours = {
        "Sky": (90, 200, 255),
        "Road": (100, 60, 100),
        "Car:0": (200, 128, 128),
        "Car:1": (120, 20, 200),
    }
    depth = np.full((375, 1242), 65535, np.uint16)
    cls = np.empty((375, 1242, 3), np.uint8)
    cls[:] = colours["Sky"]
    road = v > cy
    z_cm = np.round(100 * fy * _H_CAM / np.maximum(v - cy, 1e-9))
    depth[road & (z_cm < 65535)] = z_cm[road & (z_cm < 65535)]  # beyond 655 m: far code
    cls[road] = colours["Road"]
    for name, (u0, u1, z) in {"Car:0": (500, 600, 1500), "Car:1": (800, 900, 2500)}.items():
        car = (v >= 150) & (v <= 240) & (u >= u0) & (u <= u1)
        depth[car], cls[car] = z, colours[name]
    root = tmp_path / "0001" / "clone"
    _write_png(root / "depthgt" / "00000.png", depth)
    _write_png(root / "scenegt" / "00000.png", cls)
    (root / "0001_clone.txt").write_text(_colors_txt(colours, "Category(:id) r g b"))
    b = load_vkitti(root, stride=5)
    assert set(b.object_names) == {"Road", "Car:0", "Car:1"}
    mats = {n: o.material for n, o in zip(b.object_names, b.scene.objects, strict=True)}
    assert mats["Car:0"] == mats["Car:1"] == "car_paint_silver"
    vs, us = np.mgrid[0:375:5, 0:1242:5]
    seg = np.full(vs.shape, "?", dtype=object)
    sub = cls[::5, ::5]
    for name, c in colours.items():
        seg[(sub == c).all(axis=-1)] = name
    for name, z in (("Car:0", 15.0), ("Car:1", 25.0)):
        inner = _interior(seg == name)
        hits = _cast(b, _pixel_rays(us[inner] + _NUDGE_PX, vs[inner] + _NUDGE_PX, fx, fy, cx, cy))
        assert hits.hit.all() and np.allclose(hits.point[:, 2], z, atol=1e-6)
        assert set(np.array(b.object_names)[hits.object_id]) == {name}
    inner = _interior((seg == "Road") & (depth[::5, ::5] < 10_000))  # road up to 100 m
    hits = _cast(b, _pixel_rays(us[inner] + _NUDGE_PX, vs[inner] + _NUDGE_PX, fx, fy, cx, cy))
    assert hits.hit.all() and inner.sum() > 1000
    assert np.allclose(hits.point[:, 2], depth[::5, ::5][inner] / 100.0, atol=0.003)
    assert np.allclose(hits.point[:, 1], _H_CAM, atol=0.002)  # 0.5 cm in z, times (v - cy) / fy
    # a TOML can give one instance its own paint
    toml = tmp_path / "v1.toml"
    toml.write_text('vkitti = "0001/clone"\nstride = 5\n[materials]\n"Car:1" = "car_paint_black"\n')
    b = load_scene(toml)
    mats = {n: o.material for n, o in zip(b.object_names, b.scene.objects, strict=True)}
    assert mats["Car:1"] == "car_paint_black" and mats["Car:0"] == "car_paint_silver"


def test_vkitti_bad_frames_raise_one_line_errors(tmp_path: Path) -> None:
    depth, cls = _small_frame()

    def frame(name: str) -> Path:
        return _write_vkitti2(tmp_path / name, depth, cls, tree=False)

    def fails(path: Path, *fragments: str) -> None:
        with pytest.raises(SceneError) as e:
            load_scene(path)
        _one_line_error(e, *fragments)

    p = frame("no_class")
    (p / "classgt_00000.png").unlink()
    fails(p, "class segmentation PNG missing", "depth_00000.png")
    p = frame("no_depth")
    (p / "depth_00000.png").unlink()
    fails(p, "not a Virtual KITTI folder")
    p = frame("wrong_size")
    _write_png(p / "classgt_00000.png", cls[:-1].copy())
    fails(p, "classgt_00000.png", "40 x 11", "40 x 12")
    p = frame("bad_colour")
    odd = cls.copy()
    odd[2, 3] = (1, 2, 3)
    _write_png(p / "classgt_00000.png", odd)
    fails(p, "(1, 2, 3)", "u=3, v=2", "colors.txt")
    p = frame("bad_intrinsics")
    (p / "intrinsic.txt").write_text(
        "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]\n0 0 725.0087 725.0087 620.5 187\n"
    )
    fails(p, "principal point", "40 x 12")
    p = frame("no_intrinsics")
    (p / "intrinsic.txt").unlink()
    fails(p, "40 x 12", "1242 x 375")
    p = frame("no_table")
    (p / "colors.txt").unlink()
    fails(p, "no colour table")
    p = frame("eight_bit")
    _write_png(p / "depth_00000.png", (depth // 256).astype(np.uint8))
    fails(p, "depth_00000.png", "8-bit")
    p = frame("unknown_class")
    colours = dict(_COLOURS) | {"Bridge": (9, 9, 9)}
    (p / "colors.txt").write_text(_colors_txt(colours, "Category r g b"))
    odd = cls.copy()
    odd[9:12, 4:7] = (9, 9, 9)
    _write_png(p / "classgt_00000.png", odd)
    fails(p, "'Bridge'", "no material")
    toml = tmp_path / "bridge.toml"
    toml.write_text('vkitti = "unknown_class"\ndefault = "concrete"\nstride = 1\n')
    assert "Bridge" in load_scene(toml).object_names
    with pytest.raises(SceneError) as e:
        load_vkitti(tmp_path / "no_class", frame=3)
    _one_line_error(e, "frame 3")
    assert math.isfinite(load_vkitti(frame("ok")).scene.face_offset[-1])
