"""Pictures of a planned path: a top view over the surface (matplotlib PNG), an interactive 3D view (plotly HTML).

Both are coloured by feed.  The top view scales its size and line width to the
path's density (the mean distance between neighbouring passes, estimated as
the drawn area over the path length), so a 1 mm stepover over a 120 mm part
stays legible; where the passes are still closer than a few pixels a second
panel zooms on a window of about eight passes, with the tool's footprint drawn
to scale.  The HTML view opens on the whole part: the scene's axis ranges are
the part's bounding box, drawn to scale (``aspectmode='data'``), and the camera
looks at its centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..tolerances import TOL
from . import DPI, PATH_FORMATS, png_bytes, pyplot, unit_label

if TYPE_CHECKING:  # pragma: no cover
    from ..planning import Plan

__all__ = ["path_figure", "path_plotly", "path_png", "path_html", "render_path", "PathLayout", "path_layout",
           "FORMATS", "MAX_DRAWN"]

#: picture formats of ``path generate --plot``
FORMATS = PATH_FORMATS
#: most path samples drawn (longer paths are thinned evenly)
MAX_DRAWN = 200_000
#: the top view is widened until neighbouring passes are this far apart [px] ...
TARGET_SPACING_PX = 10.0
#: ... and where they stay closer than this, a zoom panel is added [px]
MIN_SPACING_PX = 7.0
#: a zoom panel shows this many mean pass spacings across
ZOOM_SPACINGS = 8.0
#: bounds of the main panel's width and height [in]
MIN_PANEL_IN, MAX_PANEL_IN = 6.0, 11.0
#: room for the colorbars and margins beside the panels, and for the titles and labels above and below [in]
_COLORBARS_IN, _TITLES_IN = 1.4, 2.0
#: share of a pass spacing the line covers, and the line width bounds [pt]
_LINE_SHARE, MIN_LW_PT, MAX_LW_PT = 0.4, 0.25, 1.2
#: colormap range used for feed (the light end of viridis vanishes on the grey surface)
_FEED_CMAP_TOP = 0.85


def _on_surface(plan: "Plan") -> bool:
    """False for taught paths that are not projected onto the recipe's surface (nothing to draw under them)."""
    return plan.surface is not None and plan.toolpath.meta.get("projected", True) is not False


def _surface_grid(plan: "Plan", n: int = 80):
    if plan.surface is None:  # a program path without a surface: nothing to draw under it
        nan = np.full((2, 2), np.nan)
        return nan, nan, nan
    s = plan.surface.grid(n, n)
    p = s.points_mm
    return p[..., 0], p[..., 1], p[..., 2]


def _thin(plan: "Plan"):
    tr = plan.trajectory
    step = max(1, int(np.ceil(tr.n / MAX_DRAWN)))
    return tr.points_mm[::step], tr.feed_mm_s[::step]


def _feed_cmap():
    from matplotlib import colormaps
    from matplotlib.colors import ListedColormap

    return ListedColormap(colormaps["viridis"](np.linspace(0.0, _FEED_CMAP_TOP, 256)), name="feed")


def part_bounds_mm(plan: "Plan") -> np.ndarray:
    """(2, 3) box [[xmin, ymin, zmin], [xmax, ymax, zmax]] of the part and the path [mm].

    The surface's bounding box joined with the path's (a taught path that is
    not projected onto the surface: the path's alone).
    """
    pts = plan.trajectory.points_mm
    box = np.array([pts.min(axis=0), pts.max(axis=0)], float)
    if _on_surface(plan):
        try:
            b = np.asarray(plan.surface.bounds_mm, float)
        except (AttributeError, NotImplementedError):  # pragma: no cover - surfaces without bounds
            b = None
        if b is not None and np.all(np.isfinite(b)):
            box = np.array([np.minimum(box[0], b[0]), np.maximum(box[1], b[1])])
    return box


@dataclass(frozen=True)
class PathLayout:
    """How the top view is laid out for a path's density.

    spacing_mm : estimated mean distance between neighbouring passes [mm].
    width_in, height_in : figure size [in]; dpi : resolution.
    spacing_px : that spacing on the main panel [px]; linewidth_pt : path line width [pt].
    zoom : (x0, x1, y0, y1) window of the zoom panel [mm], or None when the main panel is legible alone.
    """

    spacing_mm: float
    width_in: float
    height_in: float
    dpi: float
    spacing_px: float
    linewidth_pt: float
    zoom: tuple[float, float, float, float] | None


def path_layout(points_mm: np.ndarray, length_mm: float, dpi: float = DPI) -> PathLayout:
    """Figure size, line width and zoom window for a path of these points and this length."""
    xy = np.asarray(points_mm, float)[:, :2]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    area = float(span[0] * span[1])
    spacing = area / length_mm if length_mm > 0 else float(max(span))
    spacing = float(min(max(spacing, 1e-6), max(span)))
    aspect = float(np.clip(span[1] / span[0], 0.3, 3.0))
    # widen the main panel until passes are TARGET_SPACING_PX apart (within the width bounds), keep it not too tall
    main_w = float(np.clip(TARGET_SPACING_PX * span[0] / spacing / dpi, MIN_PANEL_IN, MAX_PANEL_IN))
    main_w = min(main_w, MAX_PANEL_IN / aspect)
    main_h = main_w * aspect
    spacing_px = spacing * main_w * dpi / span[0]
    lw = float(np.clip(_LINE_SHARE * spacing_px * 72.0 / dpi, MIN_LW_PT, MAX_LW_PT))
    zoom = None
    width = main_w + _COLORBARS_IN
    if spacing_px < MIN_SPACING_PX:
        side = min(ZOOM_SPACINGS * spacing, float(min(span)))
        # at the left edge, half way up: a zigzag's turnarounds and a Hilbert curve's cells both show there
        x0 = float(lo[0]) - 0.1 * side
        yc = float(lo[1] + 0.5 * span[1])
        zoom = (x0, x0 + side, yc - 0.5 * side, yc + 0.5 * side)
        width += min(main_h, 0.6 * main_w) + 0.6
    return PathLayout(spacing, width, main_h + _TITLES_IN, dpi, float(spacing_px), lw, zoom)


def _feed_lines(seg: np.ndarray, values: np.ndarray, cmap: Any, norm: Any, lw: float) -> Any:
    """The segments ``seg`` (n, 2, 2) coloured by ``values`` (n,) through ``norm`` and ``cmap``, as a
    LineCollection of one polyline per colour (its segments apart, split by NaN vertices).

    The colours are the ones ``LineCollection(seg, cmap=cmap, norm=norm).set_array(values)`` gives
    (the colormap's own table index of each value, as ``Colormap.__call__`` takes it), but matplotlib
    makes one Path per polyline: at most ``cmap.N`` of them instead of one per segment (167,000 for
    the order-8 die's 200,000 drawn samples: 1.2 s of the picture's 1.3 s).
    """
    from matplotlib.collections import LineCollection

    x = np.ma.filled(np.ma.asarray(norm(values), dtype=float), np.nan) * cmap.N
    x[x == cmap.N] = cmap.N - 1
    good = np.isfinite(x)  # NaN takes the colormap's "bad" colour: transparent, nothing drawn
    idx = np.clip(x[good], -1, cmap.N).astype(int)
    seg = seg[good]
    order = np.argsort(idx, kind="stable")
    idx, seg = idx[order], seg[order]
    starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]]) if len(idx) else np.zeros(0, np.int64)
    ends = np.r_[starts[1:], len(idx)]
    lines, colours = [], []
    for a, b in zip(starts.tolist(), ends.tolist()):
        v = np.full((b - a, 3, 2), np.nan)  # each segment's two ends, then a break
        v[:, :2] = seg[a:b]
        lines.append(v.reshape(-1, 2)[:-1])
        colours.append(int(idx[a]))
    # an index below 0 or at cmap.N is the colormap's under/over colour, as it would be for a value
    return LineCollection(lines, colors=cmap(np.array(colours, dtype=int)) if colours else None, linewidths=lw)


def path_figure(plan: "Plan") -> Any:
    """A matplotlib Figure: top view of the path over the surface's height map, coloured by feed.

    With a dense path a second panel zooms on a few passes (see :func:`path_layout`).
    """
    plt = pyplot()
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Rectangle

    p, f = _thin(plan)
    tr = plan.trajectory
    lay = path_layout(p, float(tr.length_mm))
    panels = 2 if lay.zoom else 1
    fig, axs = plt.subplots(1, panels, figsize=(lay.width_in, lay.height_in), dpi=lay.dpi, squeeze=False,
                            layout="constrained", gridspec_kw={"width_ratios": [lay.width_in, 0.5 * lay.width_in][:panels]})
    axs = list(axs[0])
    seg = np.stack([p[:-1, :2], p[1:, :2]], axis=1)
    fseg = 0.5 * (f[1:] + f[:-1])
    norm = Normalize(vmin=0.0, vmax=float(max(np.max(f), 1e-9)))
    cmap = _feed_cmap()
    x, y, z = _surface_grid(plan)
    shade = _on_surface(plan) and np.isfinite(z).any() and np.nanmax(z) - np.nanmin(z) > TOL.length_mm
    cs = None
    for k, ax in enumerate(axs):
        if shade:
            cs = ax.contourf(x, y, np.where(np.isfinite(z), z, np.nan), levels=24, cmap="Greys", alpha=0.45)
        if k == 0:
            lines, lw = seg, lay.linewidth_pt
        else:
            x0, x1, y0, y1 = lay.zoom
            inside = ((seg[:, :, 0].max(axis=1) >= x0) & (seg[:, :, 0].min(axis=1) <= x1)
                      & (seg[:, :, 1].max(axis=1) >= y0) & (seg[:, :, 1].min(axis=1) <= y1))
            lines, lw = seg[inside], MAX_LW_PT * 1.5
        ax.add_collection(_feed_lines(lines, fseg if k == 0 else fseg[inside], cmap, norm, lw))
        ax.plot(p[0, 0], p[0, 1], marker="^", color="tab:green", ms=8, mec="k", ls="none")
        ax.plot(p[-1, 0], p[-1, 1], marker="s", color="tab:red", ms=7, mec="k", ls="none")
        ax.set_aspect("equal")
        ax.set_xlabel(unit_label("x", "mm"))
        ax.set_ylabel(unit_label("y", "mm"))
        if k == 0:
            ax.autoscale()
            ax.set_title(f"top view: {plan.toolpath.pattern}, mean pass spacing {lay.spacing_mm:.3g} mm", fontsize=10)
        else:
            x0, x1, y0, y1 = lay.zoom
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
            ax.set_title(f"zoom: {x1 - x0:.3g} × {y1 - y0:.3g} mm", fontsize=10)
            axs[0].add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="tab:red", lw=1.2))
            d = float(plan.recipe.tool.diameter_mm)
            # the tool's footprint to scale at the first sample inside the window
            inwin = np.flatnonzero((p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1))
            if inwin.size:
                c = p[inwin[len(inwin) // 2], :2]
                ax.add_patch(Circle(tuple(c), 0.5 * d, fill=False, ec="tab:red", lw=1.2, ls="--"))
    handles = [Line2D([], [], color=cmap(0.6), lw=2, label="path (colour: feed)"),
               Line2D([], [], marker="^", color="tab:green", mec="k", ls="none", label="start"),
               Line2D([], [], marker="s", color="tab:red", mec="k", ls="none", label="end")]
    if lay.zoom:
        handles.append(Line2D([], [], color="tab:red", lw=1.2, label="zoom window"))
        handles.append(Line2D([], [], color="tab:red", ls="--",
                              label=f"tool Ø {float(plan.recipe.tool.diameter_mm):g} mm"))
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=9, frameon=False)
    from matplotlib.cm import ScalarMappable

    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=axs, label=unit_label("feed", "mm/s"), shrink=0.8)
    if cs is not None:  # under the top view: two colorbars beside several panels upset the constrained layout
        fig.colorbar(cs, ax=axs[0], label=unit_label("surface z", "mm"), shrink=0.6, location="bottom", aspect=40)
    fig.suptitle(f"{plan.recipe.name}: {plan.toolpath.pattern} path, {tr.n} points, {tr.length_mm:.0f} mm, "
                 f"{tr.duration_s:.1f} s", fontsize=11)
    return fig


def path_png(plan: "Plan") -> bytes:
    """The top view (:func:`path_figure`) as PNG bytes."""
    plt = pyplot()
    fig = path_figure(plan)
    try:
        return png_bytes(fig, dpi=fig.dpi)
    finally:
        plt.close(fig)


def path_plotly(plan: "Plan") -> Any:
    """A plotly Figure: the surface and the path in 3D, coloured by feed, opening on the whole part."""
    try:
        import plotly.graph_objects as go
    except ImportError:  # pragma: no cover - depends on the installation
        raise InputError("--plot .html needs plotly: pip install 'finplan[plot]'") from None
    x, y, z = _surface_grid(plan, 60)
    p, f = _thin(plan)
    fig = go.Figure()
    if _on_surface(plan):
        fig.add_trace(go.Surface(x=x, y=y, z=z, colorscale="Greys", opacity=0.6, showscale=False, name="surface",
                                 showlegend=True))
    fig.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines", name="path (colour: feed)",
                               line=dict(color=f, colorscale="Viridis", width=4, cmin=0.0,
                                         colorbar=dict(title=unit_label("feed", "mm/s")))))
    fig.add_trace(go.Scatter3d(x=p[:1, 0], y=p[:1, 1], z=p[:1, 2], mode="markers", name="start",
                               marker=dict(color="green", size=5, symbol="diamond")))
    fig.add_trace(go.Scatter3d(x=p[-1:, 0], y=p[-1:, 1], z=p[-1:, 2], mode="markers", name="end",
                               marker=dict(color="red", size=5, symbol="square")))
    lo, hi = part_bounds_mm(plan)
    # a flat part still gets a visible z range: pad every axis by 2 % of the largest side
    pad = 0.02 * float(max(hi - lo))
    rng = [[float(a - pad), float(b + pad)] for a, b in zip(lo, hi)]
    tr = plan.trajectory
    fig.update_layout(
        title=f"{plan.recipe.name}: {plan.toolpath.pattern} path, {tr.n} points, {tr.length_mm:.0f} mm, "
              f"{tr.duration_s:.1f} s",
        showlegend=True, legend=dict(x=0.01, y=0.99),
        scene=dict(aspectmode="data",
                   xaxis=dict(title=unit_label("x", "mm"), range=rng[0], autorange=False),
                   yaxis=dict(title=unit_label("y", "mm"), range=rng[1], autorange=False),
                   zaxis=dict(title=unit_label("z", "mm"), range=rng[2], autorange=False),
                   # looking at the centre of the part's box from above one corner: the whole box is in view
                   camera=dict(center=dict(x=0, y=0, z=0), eye=dict(x=1.25, y=-1.25, z=1.0),
                               up=dict(x=0, y=0, z=1))))
    return fig


def path_html(plan: "Plan") -> bytes:
    """A self-contained interactive 3D view (plotly, JavaScript inlined)."""
    return path_plotly(plan).to_html(include_plotlyjs=True, full_html=True).encode("utf-8")


def render_path(plan: "Plan", kind: str) -> bytes:
    """The picture for a ``.png`` or ``.html`` file."""
    if kind == ".png":
        return path_png(plan)
    if kind == ".html":
        return path_html(plan)
    raise InputError(f"--plot: the picture must be a .png or .html file, got '{kind}'")
