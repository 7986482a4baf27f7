"""Virtual KITTI frames (versions 1 and 2) as triangulated depth meshes with per-class materials.

A frame is a 16-bit depth PNG (planar z-depth in centimetres, 65535 = sky or
beyond 655 m), an RGB class-segmentation PNG with its colour table, and the
camera intrinsics. VKITTI camera axes are already the scene frame (x right,
y down, z forward), so pixel (u, v) (integer indices are pixel centres, the
OpenCV convention of the published principal point 620.5, 187 of the
1242 x 375 frames) at depth z becomes the vertex

    X = (u - cx) z / fx,   Y = (v - cy) z / fy,   Z = z.

Layouts accepted (``frame`` picks ``NNNNN``; without it the lowest number found):

* VKITTI 2 tree, the folder ``<Scene>/<variation>`` with
  ``frames/depth/Camera_<c>/depth_NNNNN.png``,
  ``frames/classSegmentation/Camera_<c>/classgt_NNNNN.png``, ``colors.txt``
  and ``intrinsic.txt`` (the depth, classSegmentation and textgt archives
  unpacked into one tree);
* VKITTI 1 tree, a folder with ``depthgt/NNNNN.png``, ``scenegt/NNNNN.png``
  and the colour table ``<world>_<variation>.txt`` (or the published
  ``<world>_<variation>_scenegt_rgb_encoding.txt``);
* a flat folder with ``depth_NNNNN.png``, ``classgt_NNNNN.png``, a colour
  table (``colors.txt``, VKITTI 2, or one ``<world>_<variation>*.txt``,
  VKITTI 1) and optionally ``intrinsic.txt``;
* the depth PNG itself, inside one of these layouts (selects its frame).

Without ``intrinsic.txt`` the published intrinsics are used (VKITTI 1:
fx = fy = 725.0, cx = 620.5, cy = 187.0; VKITTI 2: fx = fy = 725.0087), which
are only valid for 1242 x 375 frames.

Mesh rule (``docs/scenes.md``): the pixels on a grid of pitch ``stride`` are
the vertices; each grid quad gives two triangles, and a triangle is dropped if

1. a vertex is sky (class ``Sky``, or a material mapped to ``sky``) or has
   no depth (65535 or 0);
2. its plane passes closer than ``min_plane_distance_m`` (0.5 m) to the
   camera centre: a triangle seen edge-on joins two surfaces across a depth
   discontinuity. A real surface keeps its plane distance at any range (the
   road its camera height), so the test does not depend on range;
3. its vertices belong to different segments (colour entries) and their
   depths differ by more than ``edge_depth_ratio`` (5 %): an occlusion edge
   between objects.

A kept triangle takes the segment of two of its vertices (or of the nearest
one if all three differ); each segment is one scene object.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from raycast.scene import SceneObject
from spadbase.errors import SceneError
from spadscan.scenes._common import brdf_of, one_line

__all__ = [
    "CLASS_MATERIALS",
    "FrameFiles",
    "find_frame",
    "read_colour_table",
    "read_intrinsics",
    "depth_mesh_objects",
    "load_vkitti_objects",
    "VKITTI1_INTRINSICS",
    "VKITTI2_INTRINSICS",
    "FAR_CM",
]

# VKITTI category -> optics.materials key (None: no faces). Reasons in docs/scenes.md.
CLASS_MATERIALS: dict[str, str | None] = {
    "Road": "asphalt",
    "Building": "concrete",
    "Car": "car_paint_silver",
    "Truck": "car_paint_white",
    "Van": "car_paint_white",
    "Tree": "vegetation",
    "Vegetation": "vegetation",
    "Terrain": "grass",
    "GuardRail": "steel",
    "Pole": "steel",
    "TrafficLight": "steel",
    "TrafficSign": "retroreflective_sign",
    "Misc": "concrete",
    "Undefined": "concrete",
    "Sky": None,
}

VKITTI1_INTRINSICS = (725.0, 725.0, 620.5, 187.0)  # fx, fy, cx, cy [px] (Gaidon et al. 2016)
VKITTI2_INTRINSICS = (725.0087, 725.0087, 620.5, 187.0)  # intrinsic.txt of VKITTI 2.0.3
PUBLISHED_SIZE = (1242, 375)  # width, height of both versions' frames
FAR_CM = 65535  # depth code of sky / beyond range

_V2_DEPTH = re.compile(r"depth_(\d+)\.png$", re.IGNORECASE)
_V2_CLASS = re.compile(r"classgt_(\d+)\.png$", re.IGNORECASE)
_V1_FRAME = re.compile(r"(\d+)\.png$", re.IGNORECASE)


@dataclass(frozen=True)
class FrameFiles:
    """The files of one frame and how they were found."""

    depth: Path
    classgt: Path
    colors: Path
    intrinsic: Path | None
    version: int
    frame: int
    camera: int
    root: Path  # the folder named by the user (or holding the depth PNG)


def _frames(folder: Path, pattern: re.Pattern[str]) -> dict[int, Path]:
    if not folder.is_dir():
        return {}
    out: dict[int, Path] = {}
    for p in sorted(folder.iterdir()):
        m = pattern.fullmatch(p.name)
        if m and p.is_file():
            out.setdefault(int(m.group(1)), p)
    return out


def _colour_table(folder: Path) -> tuple[Path, int]:
    """``colors.txt`` (VKITTI 2) or the one ``<world>_<variation>*.txt`` (VKITTI 1)."""
    if (folder / "colors.txt").is_file():
        return folder / "colors.txt", 2
    candidates = [
        p for p in sorted(folder.glob("*.txt")) if p.name != "intrinsic.txt" and "_" in p.stem
    ]
    if len(candidates) == 1:
        return candidates[0], 1
    if not candidates:
        raise SceneError(
            f"Virtual KITTI folder {folder}: no colour table (colors.txt or "
            "<world>_<variation>.txt)"
        )
    raise SceneError(
        one_line(
            f"Virtual KITTI folder {folder}: several colour tables "
            f"({', '.join(p.name for p in candidates)}); keep one",
            400,
        )
    )


def _pick(frames: dict[int, Path], frame: int | None, folder: Path, what: str) -> int:
    if not frames:
        raise SceneError(f"Virtual KITTI folder {folder}: no {what} PNG")
    if frame is None:
        return min(frames)
    if frame not in frames:
        raise SceneError(f"Virtual KITTI folder {folder}: no {what} PNG for frame {frame}")
    return frame


def _layout(
    root: Path, camera: int
) -> tuple[Path, Path, re.Pattern[str], re.Pattern[str], Path, int | None] | None:
    """(depth dir, class dir, depth pattern, class pattern, table dir, version) of ``root``."""
    v2_depth = root / "frames" / "depth" / f"Camera_{camera}"
    if v2_depth.is_dir():
        return (
            v2_depth,
            root / "frames" / "classSegmentation" / f"Camera_{camera}",
            _V2_DEPTH,
            _V2_CLASS,
            root,
            2,
        )
    if (root / "depthgt").is_dir():
        return root / "depthgt", root / "scenegt", _V1_FRAME, _V1_FRAME, root, 1
    if any(_V2_DEPTH.fullmatch(p.name) for p in root.glob("*.png")):
        return root, root, _V2_DEPTH, _V2_CLASS, root, None
    return None


def find_frame(path: str | Path, frame: int | None = None, camera: int = 0) -> FrameFiles:
    """Locate the files of one Virtual KITTI frame (layouts in the module docstring).

    Raises
    ------
    SceneError
        If the folder matches no layout or a file of the frame is missing.
    """
    path = Path(path).resolve()
    if path.is_file():  # a depth PNG: its layout follows from where it sits
        m2, m1 = _V2_DEPTH.fullmatch(path.name), _V1_FRAME.fullmatch(path.name)
        parts = path.parts
        if (
            m2
            and len(parts) > 4
            and parts[-4:-2] == ("frames", "depth")
            and parts[-2].startswith("Camera_")
            and parts[-2][7:].isdigit()
        ):
            root, camera = path.parents[3], int(parts[-2][7:])
        elif m2:
            root = path.parent
        elif m1 and path.parent.name == "depthgt":
            root = path.parent.parent
        else:
            raise SceneError(
                f"{path} is not a Virtual KITTI depth PNG (depth_NNNNN.png, or "
                "NNNNN.png in depthgt/)"
            )
        match = m2 or m1
        assert match is not None  # one of them matched, or SceneError above
        frame = int(match.group(1))
    elif not path.is_dir():
        raise SceneError(f"Virtual KITTI frame {path} does not exist")
    else:
        root = path
    layout = _layout(root, camera)
    if layout is None:
        raise SceneError(
            f"{root} is not a Virtual KITTI folder: expected "
            f"frames/depth/Camera_{camera}/depth_NNNNN.png, depthgt/NNNNN.png "
            "or depth_NNNNN.png"
        )
    depth_dir, class_dir, depth_pat, class_pat, table_dir, version = layout
    depths = _frames(depth_dir, depth_pat)
    frame = _pick(depths, frame, depth_dir, "depth")
    classes = _frames(class_dir, class_pat)
    if frame not in classes:
        raise SceneError(
            f"Virtual KITTI frame {frame}: class segmentation PNG missing in "
            f"{class_dir} (for {depths[frame].name})"
        )
    colors, table_version = _colour_table(table_dir)
    intrinsic = table_dir / "intrinsic.txt"
    return FrameFiles(
        depths[frame],
        classes[frame],
        colors,
        intrinsic if intrinsic.is_file() else None,
        version or table_version,
        frame,
        camera,
        root,
    )


def _read_png(path: Path, what: str) -> np.ndarray:
    """(h, w, channels) array of a PNG in its own bit depth (uint8 or uint16)."""
    import OpenImageIO as oiio

    if not path.is_file():
        raise SceneError(f"{what} PNG {path} does not exist")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise SceneError(one_line(f"{what} PNG {path} does not open ({oiio.geterror()})"))
    try:
        spec = inp.spec()
        fmt = {"uint8": oiio.UINT8, "uint16": oiio.UINT16}.get(str(spec.format))
        if fmt is None:
            raise SceneError(f"{what} PNG {path} has pixel format {spec.format}, not 8 or 16 bit")
        pixels = inp.read_image(fmt)
    finally:
        inp.close()
    if pixels is None:
        raise SceneError(one_line(f"{what} PNG {path} does not read ({oiio.geterror()})"))
    pixels = np.asarray(pixels)
    return pixels.reshape(spec.height, spec.width, spec.nchannels)


def read_colour_table(path: Path) -> list[tuple[str, tuple[int, int, int]]]:
    """Entries ``(name, (r, g, b))`` of a VKITTI colour table (either version).

    VKITTI 2 ``colors.txt``: ``Category r g b`` lines; VKITTI 1: ``Category(:id) r g b``
    (``Car:3`` is instance 3 of class Car). A first line that is not ``name r g b``
    with integers is a header.
    """
    entries: list[tuple[str, tuple[int, int, int]]] = []
    seen: dict[tuple[int, int, int], str] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(one_line(f"colour table {path} does not read ({exc})")) from None
    first = True
    for number, line in enumerate(lines, 1):
        fields = line.split()
        if not fields:
            continue
        try:
            if len(fields) < 4:
                raise ValueError
            rgb = (int(fields[-3]), int(fields[-2]), int(fields[-1]))
            if not all(0 <= c <= 255 for c in rgb):
                raise ValueError
        except ValueError:
            if first:
                first = False
                continue
            raise SceneError(
                one_line(f"colour table {path} line {number}: {line.strip()!r} is not 'name r g b'")
            ) from None
        first = False
        name = " ".join(fields[:-3])
        if rgb in seen and seen[rgb] != name:
            raise SceneError(
                f"colour table {path}: colour {rgb} is both {seen[rgb]!r} and {name!r}"
            )
        if rgb not in seen:
            seen[rgb] = name
            entries.append((name, rgb))
    if not entries:
        raise SceneError(f"colour table {path} holds no entries")
    return entries


def read_intrinsics(path: Path, frame: int, camera: int) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` [px] of ``frame`` and ``camera`` from a VKITTI 2 ``intrinsic.txt``."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(one_line(f"intrinsics {path} do not read ({exc})")) from None
    for number, line in enumerate(lines, 1):
        fields = line.split()
        if not fields:
            continue
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if number == 1:
                continue  # header: frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]
            raise SceneError(
                one_line(
                    f"intrinsics {path} line {number}: {line.strip()!r} "
                    "is not 'frame cameraID fx fy cx cy'"
                )
            ) from None
        if len(values) != 6:
            raise SceneError(
                one_line(
                    f"intrinsics {path} line {number}: {line.strip()!r} "
                    "is not 'frame cameraID fx fy cx cy'"
                )
            )
        if int(values[0]) == frame and int(values[1]) == camera:
            fx, fy, cx, cy = values[2:]
            if not (fx > 0 and fy > 0):
                raise SceneError(f"intrinsics {path} line {number}: focal lengths must be > 0")
            return fx, fy, cx, cy
    raise SceneError(f"intrinsics {path}: no line for frame {frame} camera {camera}")


def _segment_labels(
    rgb: np.ndarray, table: list[tuple[str, tuple[int, int, int]]], path: Path, table_path: Path
) -> np.ndarray:
    """(h, w) index into ``table`` of each pixel's colour; SceneError for unknown colours."""
    code = (
        (rgb[..., 0].astype(np.int32) << 16)
        | (rgb[..., 1].astype(np.int32) << 8)
        | rgb[..., 2].astype(np.int32)
    )
    codes = np.array([(r << 16) | (g << 8) | b for _, (r, g, b) in table], dtype=np.int32)
    order = np.argsort(codes)
    sorted_codes = codes[order]
    pos = np.clip(np.searchsorted(sorted_codes, code), 0, len(codes) - 1)
    found = sorted_codes[pos] == code
    if not found.all():
        v, u = np.argwhere(~found)[0]
        c = int(code[v, u])
        colour = (c >> 16, (c >> 8) & 255, c & 255)
        raise SceneError(
            f"class PNG {path}: colour {colour} at pixel (u={u}, v={v}) is not in "
            f"the colour table {table_path} ({int((~found).sum())} pixels)"
        )
    return order[pos]


def _segment_material(
    name: str,
    materials: Mapping[str, str],
    default: str | None,
    files: FrameFiles,
    mapping_file: Path | None,
) -> str | None:
    category = name.split(":", 1)[0]
    material: str | None
    if name in materials:
        material = materials[name]
    elif category in materials:
        material = materials[category]
    elif category in CLASS_MATERIALS:
        material = CLASS_MATERIALS[category]
    elif default is not None:
        material = default
    else:
        where = f"[materials] of {mapping_file}" if mapping_file else "a scene TOML's [materials]"
        raise SceneError(
            f"Virtual KITTI class {category!r} (colour table {files.colors}) has "
            f"no material: map it in {where}"
        )
    return None if material in (None, "sky") else material


def depth_mesh_objects(
    depth_cm: np.ndarray,
    labels: np.ndarray,
    names: list[str],
    materials: list[str | None],
    intrinsics: tuple[float, float, float, float],
    *,
    stride: int = 1,
    min_plane_distance_m: float = 0.5,
    edge_depth_ratio: float = 0.05,
) -> list[SceneObject[trimesh.Trimesh]]:
    """One object per segment of a depth image, triangulated by the rule of the module docstring.

    Parameters
    ----------
    depth_cm : (h, w) uint16
        Planar z-depth [cm]; 0 and 65535 are no surface.
    labels : (h, w) int
        Segment index of each pixel into ``names`` / ``materials``.
    names, materials : list
        Object name and material of each segment (material None: no faces).
    intrinsics : (fx, fy, cx, cy)
        [px], pixel centres at integer (u, v).
    stride : int
        Grid pitch [px] of the vertices.
    """
    fx, fy, cx, cy = intrinsics
    h, w = depth_cm.shape
    rows, cols = np.arange(0, h, stride), np.arange(0, w, stride)
    d = depth_cm[np.ix_(rows, cols)]
    lab = labels[np.ix_(rows, cols)]
    solid = np.array([m is not None for m in materials], dtype=bool)
    valid = (d != 0) & (d != FAR_CM) & solid[lab]
    z = d.astype(np.float64) / 100.0
    u, v = np.meshgrid(cols.astype(np.float64), rows.astype(np.float64))
    verts = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1).reshape(-1, 3)
    idx = np.arange(len(rows) * len(cols)).reshape(len(rows), len(cols))
    tl, tr, bl, br = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, :-1].ravel(),
        idx[1:, 1:].ravel(),
    )
    faces = np.concatenate([np.stack([tl, bl, tr], 1), np.stack([tr, bl, br], 1)])
    valid_f, lab_f, z_f = valid.ravel(), lab.ravel(), z.ravel()
    keep = valid_f[faces].all(axis=1)
    faces = faces[keep]
    p = verts[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area2 = np.linalg.norm(normal, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        plane_distance = np.abs(np.einsum("ij,ij->i", normal, p[:, 0])) / area2
    labs, zs = lab_f[faces], z_f[faces]
    same = (labs[:, 0] == labs[:, 1]) & (labs[:, 1] == labs[:, 2])
    step = zs.max(axis=1) / zs.min(axis=1) - 1.0
    keep = (
        (area2 > 0) & (plane_distance >= min_plane_distance_m) & (same | (step <= edge_depth_ratio))
    )
    faces, labs, zs = faces[keep], labs[keep], zs[keep]
    segment = np.where(
        (labs[:, 0] == labs[:, 1]) | (labs[:, 0] == labs[:, 2]),
        labs[:, 0],
        np.where(
            labs[:, 1] == labs[:, 2], labs[:, 1], labs[np.arange(len(labs)), np.argmin(zs, axis=1)]
        ),
    )
    objects = []
    for k, (name, material) in enumerate(zip(names, materials, strict=True)):
        sel = faces[segment == k]
        if material is None or not len(sel):
            continue
        used, inverse = np.unique(sel, return_inverse=True)
        mesh = trimesh.Trimesh(vertices=verts[used], faces=inverse.reshape(-1, 3), process=False)
        objects.append(SceneObject(name, mesh, brdf_of(material), material))
    return objects


def load_vkitti_objects(
    path: str | Path,
    *,
    frame: int | None = None,
    camera: int = 0,
    stride: int = 2,
    min_plane_distance_m: float = 0.5,
    edge_depth_ratio: float = 0.05,
    materials: Mapping[str, str] | None = None,
    default: str | None = None,
    transform: np.ndarray | None = None,
    mapping_file: Path | None = None,
) -> tuple[list[SceneObject[trimesh.Trimesh]], FrameFiles]:
    """The scene objects of one Virtual KITTI frame and the files they came from.

    Parameters
    ----------
    path : str or Path
        A frame folder or depth PNG (layouts in the module docstring).
    frame, camera : int
        Frame number (None: the lowest found) and VKITTI 2 camera.
    stride : int
        Vertex grid pitch [px]; the face count falls as 1 / stride^2. The default 2
        (0.16 degrees at fx = 725) is a third of the automotive preset's 0.5-degree
        pixel: a 1242 x 375 frame gives ~180 000 faces (stride 1: ~730 000, 3.5 s
        to load and build).
    min_plane_distance_m, edge_depth_ratio : float
        Discontinuity rules 2 and 3 of the module docstring.
    materials : mapping, optional
        Overrides of :data:`CLASS_MATERIALS`, by entry name (``"Car:3"``) or class.
    default : str, optional
        Material of classes neither table knows.
    transform : (4, 4) float, optional
        Applied to the vertices (the frame is the camera's by default).
    """
    files = find_frame(path, frame, camera)
    depth = _read_png(files.depth, "depth")
    if depth.dtype != np.uint16:
        raise SceneError(
            f"depth PNG {files.depth} is 8-bit; Virtual KITTI depth is 16-bit (centimetres)"
        )
    rgb = _read_png(files.classgt, "class")
    if rgb.dtype != np.uint8 or rgb.shape[2] < 3:
        raise SceneError(f"class PNG {files.classgt} is not an 8-bit RGB image")
    (h, w), (hc, wc) = depth.shape[:2], rgb.shape[:2]
    if (h, w) != (hc, wc):
        raise SceneError(
            f"class PNG {files.classgt} is {wc} x {hc} pixels but depth PNG "
            f"{files.depth} is {w} x {h}"
        )
    if files.intrinsic is not None:
        intrinsics = read_intrinsics(files.intrinsic, files.frame, files.camera)
        source = str(files.intrinsic)
    else:
        if (w, h) != PUBLISHED_SIZE:
            raise SceneError(
                f"depth PNG {files.depth} is {w} x {h} pixels: without an "
                f"intrinsic.txt beside {files.colors.name} only the published "
                f"{PUBLISHED_SIZE[0]} x {PUBLISHED_SIZE[1]} frames are known"
            )
        intrinsics = VKITTI1_INTRINSICS if files.version == 1 else VKITTI2_INTRINSICS
        source = f"the published VKITTI {files.version} intrinsics"
    _, _, cx, cy = intrinsics
    if not (w / 4 <= cx <= 3 * w / 4 and h / 4 <= cy <= 3 * h / 4):
        raise SceneError(
            f"depth PNG {files.depth} is {w} x {h} pixels but the principal "
            f"point ({cx:g}, {cy:g}) of {source} lies outside its central half: "
            "wrong intrinsics or a cropped/resized frame"
        )
    table = read_colour_table(files.colors)
    labels = _segment_labels(rgb[..., :3], table, files.classgt, files.colors)
    present = np.zeros(len(table), dtype=bool)
    present[np.unique(labels)] = True
    mats: list[str | None] = [
        _segment_material(name, materials or {}, default, files, mapping_file)
        if present[k]
        else None
        for k, (name, _) in enumerate(table)
    ]
    objects = depth_mesh_objects(
        depth[..., 0],
        labels,
        [n for n, _ in table],
        mats,
        intrinsics,
        stride=stride,
        min_plane_distance_m=min_plane_distance_m,
        edge_depth_ratio=edge_depth_ratio,
    )
    if transform is not None and not np.array_equal(transform, np.eye(4)):
        for o in objects:
            o.mesh.apply_transform(transform)
    if not objects:
        raise SceneError(f"Virtual KITTI frame {files.depth} holds no surface (all sky or far)")
    return objects, files
