"""Writers and frame metrics of ``spadscan scan`` (issue 5).

======================  ==========================================================
module                  holds
======================  ==========================================================
``exr``                 :func:`write_frame_exr`, :func:`read_frame_exr`: the frame's
                        named float32 channels in one OpenEXR file (OpenImageIO)
``ply``                 :func:`frame_points`, :func:`frame_cloud`,
                        :func:`write_points_ply`, :func:`read_points_ply`
                        (binary PLY x, y, z, intensity through trimesh)
``metrics``             :func:`architecture_metrics` (within +-15 cm, valid,
                        detected and false-alarm fractions, bias, RMSE, binned
                        by range and reflectivity)
``preview``             :func:`write_preview`: the paper's Fig. 8 as a PNG;
                        :func:`write_intensity_images` (Fig. 7's intensity)
``cube``                :class:`HistogramCube`, :func:`read_cube`: per-column
                        streamed HDF5 histogram cube with resume
``_atomic``             :func:`atomic_path`, :class:`OutputError`
======================  ==========================================================

Every file writer is atomic (temporary sibling, then :func:`os.replace`); the
cube instead marks each finished column. The names below are loaded lazily, so
importing this package does not import OpenImageIO, trimesh, h5py or
matplotlib until a writer is used.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from spadscan.outputs._atomic import OutputError, atomic_path
    from spadscan.outputs.cube import HistogramCube, histogram_attrs, read_cube
    from spadscan.outputs.exr import read_frame_exr, write_frame_exr
    from spadscan.outputs.metrics import (
        architecture_metrics,
        shown_range_m,
        surface_mask,
        within_tolerance_mask,
    )
    from spadscan.outputs.ply import frame_cloud, frame_points, read_points_ply, write_points_ply
    from spadscan.outputs.preview import chase_view, write_intensity_images, write_preview

_EXPORTS: dict[str, str] = {
    "OutputError": "_atomic",
    "atomic_path": "_atomic",
    "HistogramCube": "cube",
    "histogram_attrs": "cube",
    "read_cube": "cube",
    "read_frame_exr": "exr",
    "write_frame_exr": "exr",
    "architecture_metrics": "metrics",
    "shown_range_m": "metrics",
    "surface_mask": "metrics",
    "within_tolerance_mask": "metrics",
    "frame_cloud": "ply",
    "frame_points": "ply",
    "read_points_ply": "ply",
    "write_points_ply": "ply",
    "chase_view": "preview",
    "write_preview": "preview",
    "write_intensity_images": "preview",
}

__all__ = [
    "HistogramCube",
    "OutputError",
    "architecture_metrics",
    "atomic_path",
    "chase_view",
    "frame_cloud",
    "frame_points",
    "histogram_attrs",
    "read_cube",
    "read_frame_exr",
    "read_points_ply",
    "shown_range_m",
    "surface_mask",
    "within_tolerance_mask",
    "write_frame_exr",
    "write_intensity_images",
    "write_points_ply",
    "write_preview",
]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
