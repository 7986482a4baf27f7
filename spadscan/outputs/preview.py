r"""``preview.png``: the paper's Fig. 8 as one figure (matplotlib, Agg, no display).

One row for the truth and one per architecture. Left, the depth map: the
estimate where it is valid and within :math:`\pm\tau` of the truth, every
other pixel drawn at ``max_range_m`` (the paper: "incorrect depth estimates are
set to 200 m for improved visual contrast"); the truth row shows the truth
range, sky at ``max_range_m``. All depth maps share one colour map and limits,
with a colour bar in metres, and keep the true pixel aspect (0.5 x 0.5 deg on
the automotive frame: a 96 x 15 deg strip; with ``fov_deg`` the axes are in
degrees). The panel title gives the within-tolerance fraction of
:func:`spadscan.outputs.metrics.architecture_metrics`.

Right, the point cloud from a virtual "chase" camera above and behind the
scanner, looking forward and down (a pinhole projection, far points drawn
first), coloured by intensity scaled per row between its 2nd and 98th
percentile (the architectures' intensity units differ). Every row uses the
same view.

The figure is built on a bare :class:`matplotlib.figure.Figure` with the Agg
canvas, so it neither touches pyplot's global state nor needs a display.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from matplotlib import rc_context
from matplotlib.axis import Axis
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PathCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.markers import MarkerStyle
from matplotlib.patches import Rectangle
from matplotlib.ticker import FixedLocator
from matplotlib.transforms import Bbox, BboxTransform, IdentityTransform, TransformedBbox

from spadscan.outputs._atomic import atomic_path
from spadscan.outputs.metrics import architecture_metrics, shown_range_m, surface_mask

__all__ = ["chase_view", "write_intensity_images", "write_preview"]

Estimate = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(range_m, valid, intensity), each (rows, cols)."""
Cloud = tuple[np.ndarray, np.ndarray]
"""(points_m (n, 3), intensity (n,))."""

DEPTH_CMAP = "turbo"
# Every panel title at the top of its axes, given rather than found: matplotlib's
# automatic title placement measures every tick label of the figure at each draw
# (~20 % of the preview's time) to find no top-side ticks here, i.e. this same 1.0.
_TITLE_Y = 1.0
INTENSITY_CMAP = "plasma"


@dataclass(frozen=True)
class _Layout:
    """Panel positions in inches: depth strip | bar | gap | cloud | bar, one row each."""

    n_rows: int
    depth_w_in: float
    depth_h_in: float
    row_in: float
    top_in: float
    bottom_in: float
    left_in: float = 0.55
    bar_w_in: float = 0.12
    cloud_w_in: float = 3.4
    cloud_h_in: float = 1.45
    gap_in: float = 0.55
    right_in: float = 0.45

    @classmethod
    def of(cls, n_rows: int, strip_aspect: float, title: bool, labels: bool) -> _Layout:
        depth_w = 7.0
        depth_h = min(depth_w / strip_aspect, 4.0)
        depth_w = depth_h * strip_aspect
        row = max(depth_h, 1.45) + 0.4
        return cls(n_rows, depth_w, depth_h, row, 0.45 if title else 0.15, 0.4 if labels else 0.2)

    @property
    def width_in(self) -> float:
        return (
            self.left_in
            + self.depth_w_in
            + 0.1
            + self.bar_w_in
            + self.gap_in
            + self.cloud_w_in
            + 0.08
            + self.bar_w_in
            + self.right_in
        )

    @property
    def height_in(self) -> float:
        return self.top_in + self.n_rows * self.row_in + self.bottom_in

    def _rect(
        self, x_in: float, y_in: float, w_in: float, h_in: float
    ) -> tuple[float, float, float, float]:
        return (
            x_in / self.width_in,
            y_in / self.height_in,
            w_in / self.width_in,
            h_in / self.height_in,
        )

    def _row_centre_in(self, k: int) -> float:
        """Height of row k's centre above the figure's bottom (row 0 at the top)."""
        return self.bottom_in + (self.n_rows - k - 0.5) * self.row_in - 0.12

    def depth_rect(self, k: int) -> tuple[float, float, float, float]:
        y = self._row_centre_in(k) - self.depth_h_in / 2
        return self._rect(self.left_in, y, self.depth_w_in, self.depth_h_in)

    def cloud_rect(self, k: int) -> tuple[float, float, float, float]:
        x = self.left_in + self.depth_w_in + 0.1 + self.bar_w_in + self.gap_in
        y = self._row_centre_in(k) - self.cloud_h_in / 2
        return self._rect(x, y, self.cloud_w_in, self.cloud_h_in)

    def _bar_rect(self, x_in: float) -> tuple[float, float, float, float]:
        lo = self._row_centre_in(self.n_rows - 1) - self.cloud_h_in / 2
        hi = self._row_centre_in(0) + self.cloud_h_in / 2
        return self._rect(x_in, lo, self.bar_w_in, hi - lo)

    def depth_bar_rect(self) -> tuple[float, float, float, float]:
        return self._bar_rect(self.left_in + self.depth_w_in + 0.1)

    def cloud_bar_rect(self) -> tuple[float, float, float, float]:
        return self._bar_rect(self.width_in - self.right_in - self.bar_w_in)


def chase_view(
    points_m: np.ndarray,
    *,
    max_range_m: float,
    eye_m: tuple[float, float, float] | None = None,
    target_m: tuple[float, float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""Pinhole projection of scene points from a camera above and behind the scanner.

    With eye :math:`E`, target :math:`T`, forward :math:`\hat f = (T-E)/|T-E|`,
    right :math:`\hat r = \hat y \times \hat f / |\cdot|` and down
    :math:`\hat d = \hat f \times \hat r` (OpenCV axes, +y down), a point
    :math:`p` maps to :math:`u = \hat r\cdot(p-E) / \hat f\cdot(p-E)`,
    :math:`v = -\hat d\cdot(p-E) / \hat f\cdot(p-E)` (v up).

    Parameters
    ----------
    points_m : (n, 3) array
        Scene-frame points [m].
    max_range_m : float
        Scales the default view: eye at (0, -0.12 R, -0.1 R) (12 % of R above,
        10 % behind), target at (0, 0, 0.3 R) [m].
    eye_m, target_m : 3-tuples, optional
        Override the default camera [m].

    Returns
    -------
    u, v : (m,) ndarray
        Image-plane coordinates (tangent units, u right, v up) of the points in
        front of the camera, ordered far to near.
    depth_m : (m,) ndarray
        Their distance along the view axis [m]; the kept points are those with
        depth above 1 % of ``max_range_m``.
    index : (m,) ndarray of int
        Which input point each output is (``values[index]`` reorders per-point data).
    """
    r_max = float(max_range_m)
    eye = np.array(eye_m if eye_m is not None else (0.0, -0.12 * r_max, -0.1 * r_max))
    target = np.array(target_m if target_m is not None else (0.0, 0.0, 0.3 * r_max))
    f = target - eye
    f /= np.linalg.norm(f)
    right = np.cross([0.0, 1.0, 0.0], f)
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    rel = np.asarray(points_m, dtype=np.float64).reshape(-1, 3) - eye
    depth = rel @ f
    index = np.flatnonzero(depth > 0.01 * r_max)
    index = index[np.argsort(-depth[index], kind="stable")]
    rel, depth = rel[index], depth[index]
    return (rel @ right) / depth, -(rel @ down) / depth, depth, index


def _robust_norm(values: np.ndarray) -> Normalize:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return Normalize(0.0, 1.0)
    lo, hi = (float(x) for x in np.percentile(finite, [2.0, 98.0]))
    if hi <= lo:  # constant intensity: the middle of the colour map
        half = max(abs(lo), 1.0) * 0.5
        return Normalize(lo - half, lo + half)
    return Normalize(lo, hi)


def _view_limits(views: list[tuple[np.ndarray, np.ndarray]]) -> tuple[tuple, tuple]:
    """Shared panel limits: the 0.5-99.5 % extent of all projected points, with a margin."""
    u = np.concatenate([np.asarray(v[0]) for v in views]) if views else np.zeros(0)
    w = np.concatenate([np.asarray(v[1]) for v in views]) if views else np.zeros(0)
    if u.size < 2:
        return (-1.0, 1.0), (-0.5, 0.5)
    (u0, u1), (w0, w1) = np.percentile(u, [0.5, 99.5]), np.percentile(w, [0.5, 99.5])
    du, dw = max(u1 - u0, 1e-3) * 0.05, max(w1 - w0, 1e-3) * 0.05
    return (u0 - du, u1 + du), (w0 - dw, w1 + dw)


def _ticks_in_view(axis: Axis) -> list[float]:
    """The major tick positions matplotlib's default locator picks, inside the view only.

    Set on each depth strip as a fixed locator: the same ticks are drawn, but
    matplotlib neither re-runs the locator per strip nor makes (and styles) Tick
    objects for the positions outside the view that it would then hide.
    """
    lo, hi = sorted(axis.get_view_interval())
    locs = np.asarray(axis.get_majorticklocs(), dtype=np.float64)
    return locs[(locs >= lo) & (locs <= hi)].tolist()


def _cloud_panel(
    fig: Figure,
    rect: tuple[float, float, float, float],
    ulim: tuple[float, float],
    vlim: tuple[float, float],
    view: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
) -> PathCollection | None:
    """One point-cloud panel drawn on the figure itself, without an Axes.

    A dark rectangle at ``rect`` (figure fractions) and, for a ``view`` (u, v,
    intensity), 1.5 pt^2 squares at the image-plane points mapped linearly from
    ``ulim`` x ``vlim`` onto it, clipped to it: what an Axes with those limits and
    no ticks shows, without the Axes' axis, tick and spine objects (each Axes costs
    ~20 ms of CPU to make and draw; the five cloud panels were ~40 % of the preview).
    """
    box = TransformedBbox(Bbox.from_bounds(*rect), fig.transFigure)
    fig.add_artist(
        Rectangle(
            rect[:2],
            rect[2],
            rect[3],
            transform=fig.transFigure,
            facecolor="0.1",
            edgecolor="black",
            linewidth=0.8,
        )
    )
    if view is None:
        return None
    u, w, colour = view
    data_to_panel = BboxTransform(Bbox([[ulim[0], vlim[0]], [ulim[1], vlim[1]]]), box)
    art = PathCollection(
        (MarkerStyle("s").get_path().transformed(MarkerStyle("s").get_transform()),),
        sizes=[1.5],
        offsets=np.column_stack([u, w]),
        offset_transform=data_to_panel,
        linewidths=0,
        cmap=INTENSITY_CMAP,
        norm=_robust_norm(colour),
    )
    art.set_array(colour)
    art.set_transform(IdentityTransform())
    art.set_clip_box(box)
    fig.add_artist(art)
    return art


def write_preview(
    path: str | os.PathLike[str],
    truth_range_m: np.ndarray,
    estimates: Mapping[str, Estimate],
    points: Mapping[str, Cloud],
    *,
    max_range_m: float = 200.0,
    tolerance_m: float = 0.15,
    title: str = "",
    fov_deg: tuple[float, float] | None = None,
    dpi: float = 100.0,
) -> None:
    """Draw the truth and every architecture's depth map and point cloud into one PNG.

    Parameters
    ----------
    path : path-like
        Output PNG; written under a temporary name and renamed when complete.
    truth_range_m : (rows, cols) array
        Truth range [m] (NaN = sky); row 0 is the top of the field.
    estimates : mapping of str to (range_m, valid, intensity)
        Per architecture, in display order, three (rows, cols) arrays (the
        intensity image is not drawn: the clouds carry their own).
    points : mapping of str to (points_m (n, 3), intensity (n,))
        Point cloud per row name (an architecture, or ``"truth"``); a row
        without one shows an empty panel.
    max_range_m : float, default 200
        Depth colour limit and the value drawn for rejected pixels [m].
    tolerance_m : float, default 0.15
        The :math:`\\pm` window around the truth of a shown estimate [m].
    title : str
        Figure title.
    fov_deg : (fov_x, fov_y), optional
        Field of view [deg]; the depth maps then have axes in degrees
        (azimuth right, elevation up). Without it, pixels are drawn square.
    dpi : float, default 100
        Resolution; the figure is about 12.4 in wide (1240 px at 100 dpi for the
        automotive strip) and 2 in per row high.
    """
    truth = np.asarray(truth_range_m, dtype=np.float64)
    if truth.ndim != 2:
        raise ValueError(f"truth_range_m must be (rows, cols), got {truth.shape}")
    n_rows_px, n_cols_px = truth.shape
    for name, (r, v, _i) in estimates.items():
        if np.shape(r) != truth.shape or np.shape(v) != truth.shape:
            raise ValueError(f"estimate {name!r} does not match the truth's shape {truth.shape}")

    if fov_deg is not None:
        fx, fy = float(fov_deg[0]), float(fov_deg[1])
        extent = (-fx / 2, fx / 2, -fy / 2, fy / 2)
        strip_aspect = fx / fy
    else:
        extent = (-0.5, n_cols_px - 0.5, n_rows_px - 0.5, -0.5)
        strip_aspect = n_cols_px / n_rows_px

    rows = [("truth", np.where(surface_mask(truth, max_range_m), truth, max_range_m), None)]
    for name, (r, v, _i) in estimates.items():
        shown = shown_range_m(truth, r, v, max_range_m=max_range_m, tolerance_m=tolerance_m)
        m = architecture_metrics(truth, r, v, max_range_m=max_range_m, tolerance_m=tolerance_m)
        rows.append((name, shown, m["within_tolerance_fraction"]))

    views: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for name, _, _ in rows:
        if name not in points:
            continue
        xyz = np.asarray(points[name][0], dtype=np.float64).reshape(-1, 3)
        intensity = np.asarray(points[name][1], dtype=np.float64).reshape(-1)
        if intensity.size != xyz.shape[0]:
            raise ValueError(
                f"points {name!r}: {xyz.shape[0]} points, {intensity.size} intensities"
            )
        u, w, _depth, index = chase_view(xyz, max_range_m=max_range_m)
        views[name] = (u, w, intensity[index])
    ulim, vlim = _view_limits([(u, w) for u, w, _ in views.values()])

    layout = _Layout.of(len(rows), strip_aspect, bool(title), fov_deg is not None)
    fig = Figure(figsize=(layout.width_in, layout.height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    depth_norm = Normalize(0.0, float(max_range_m))
    depth_image = cloud_art = None
    ticks: tuple[list[float], list[float]] | None = None
    for k, (name, shown, fraction) in enumerate(rows):
        ax = fig.add_axes(layout.depth_rect(k))
        depth_image = ax.imshow(
            shown,
            cmap=DEPTH_CMAP,
            norm=depth_norm,
            extent=extent,
            aspect="auto",
            interpolation="nearest",
            origin="upper",
        )
        label = (
            name
            if fraction is None
            else (f"{name}: {100.0 * fraction:.1f} % within \u00b1{100 * tolerance_m:g} cm")
        )
        ax.set_title(label, fontsize=9, loc="left", pad=3, y=_TITLE_Y)
        ax.tick_params(labelsize=7, labelbottom=k == len(rows) - 1)
        if ticks is None:  # every strip has the same size and limits: the same ticks
            ticks = (_ticks_in_view(ax.xaxis), _ticks_in_view(ax.yaxis))
        ax.xaxis.set_major_locator(FixedLocator(ticks[0]))
        ax.yaxis.set_major_locator(FixedLocator(ticks[1]))
        if fov_deg is not None:
            ax.set_ylabel("elev. [deg]", fontsize=7)
            if k == len(rows) - 1:
                ax.set_xlabel("azimuth [deg]", fontsize=8)
        cloud = _cloud_panel(fig, layout.cloud_rect(k), ulim, vlim, views.get(name))
        cloud_art = cloud if cloud is not None else cloud_art
        x0, y0, width, height = layout.cloud_rect(k)
        n_points = f"{views[name][0].size} points" if name in views else "no points"
        fig.text(
            x0 + width / 2,
            y0 + height + 3.0 / 72.0 / layout.height_in,  # pad=3 pt, as an Axes title's
            f"{name}: {n_points}",
            fontsize=8,
            ha="center",
            va="baseline",
        )
    assert depth_image is not None  # rows is never empty
    cbar = fig.colorbar(depth_image, cax=fig.add_axes(layout.depth_bar_rect()))
    cbar.set_label("range [m]", fontsize=8)
    cbar.ax.tick_params(labelsize=7)
    if cloud_art is not None:
        icbar = fig.colorbar(cloud_art, cax=fig.add_axes(layout.cloud_bar_rect()), ticks=[])
        icbar.set_label("intensity (2-98 % per row)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10, y=1 - 0.1 / layout.height_in, va="top")
    # Unhinted glyphs: the same text, its outlines and advances moved by sub-pixel amounts, ~40 %
    # less CPU per text (FreeType's auto-hinter; ~50 texts here, 0.03 s). zlib level 3
    # instead of PIL's 6: the same pixels, ~20 % more bytes, half the encoding CPU.
    with atomic_path(path) as tmp, rc_context({"text.hinting": "no_hinting"}):
        fig.savefig(tmp, format="png", dpi=dpi, pil_kwargs={"compress_level": 3})


def write_intensity_images(
    path: str | os.PathLike[str],
    estimates: Mapping[str, Estimate],
    *,
    fov_deg: tuple[float, float] | None = None,
    title: str = "",
    dpi: float = 100.0,
) -> None:
    """One intensity image per architecture (the paper's Fig. 7, right): valid pixels only.

    Each image is scaled between its own 2nd and 98th percentile (the
    architectures count different things: conversions, edges, SPAD-high
    samples); invalid pixels are left blank. Written atomically.
    """
    names = list(estimates)
    first = next(iter(estimates.values()))[0]
    n_rows, n_cols = first.shape
    extent = None
    aspect_hw = n_rows / n_cols
    if fov_deg is not None:
        extent = (-fov_deg[0] / 2, fov_deg[0] / 2, -fov_deg[1] / 2, fov_deg[1] / 2)
        aspect_hw = fov_deg[1] / fov_deg[0]
    width_in = 6.0
    panel_h = max(1.0, width_in * aspect_hw)
    fig = Figure(figsize=(width_in + 1.2, (panel_h + 0.5) * len(names) + 0.5))
    FigureCanvasAgg(fig)
    for k, name in enumerate(names):
        _range, valid, intensity = estimates[name]
        shown = np.where(np.asarray(valid, bool), np.asarray(intensity, float), np.nan)
        ax = fig.add_subplot(len(names), 1, k + 1)
        art = ax.imshow(
            shown,
            cmap=INTENSITY_CMAP,
            norm=_robust_norm(shown),
            extent=extent,
            origin="upper",
            interpolation="nearest",
            aspect="auto",
        )
        ax.set_title(f"{name}: intensity (valid pixels)", fontsize=9)
        ax.tick_params(labelsize=7)
        if fov_deg is not None:
            ax.set_ylabel("elev. [deg]", fontsize=8)
        fig.colorbar(art, ax=ax, fraction=0.04, pad=0.01).ax.tick_params(labelsize=7)
    if fov_deg is not None:
        ax.set_xlabel("azimuth [deg]", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.98 if title else 1.0))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
