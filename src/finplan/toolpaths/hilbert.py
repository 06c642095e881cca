"""Hilbert fractal paths from the L-system of seed 000.

Axiom ``L``; rules ``L -> +RF-LFL-FR+`` and ``R -> -LF+RFR+FL-``; ``F`` one
cell forward, ``+``/``-`` quarter turns.  Read from cell (0, 0) facing +i with
``+`` a left (counter-clockwise) turn, the cell order equals the standard
Hilbert curve (``hilbertcurve``'s ``points_from_distances``) exactly; seed 000
calls ``+`` clockwise, which gives its mirror image (a symmetry of the square).
:func:`hilbert_cells` builds that same cell order from the curve's
self-similarity (four transformed copies per order), 40x faster than reading
the string; :func:`lsystem_cells` is the turtle reading it is checked against.

In a polygon region the cells whose centres fall outside are skipped; the path
links the remaining cells in Hilbert order with straight moves where those stay
inside, and otherwise (across a hole of a trimmed face, around the notch of a
non-convex polygon) with the shortest walk through neighbouring kept cells
(:func:`link_inside`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .._types import IntArray
from ..errors import PathError

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry.base import Surface
    from ..recipe import PathSpec, ToolSpec
    from .model import Toolpath

#: largest order planned: 4^10 cells (about 1M points, a few hundred MB with the trajectory)
MAX_ORDER = 10
#: bytes per cell of the planned arrays (path, trajectory, frames), for the memory message: the peak
#: resident-memory rise of ``plan()`` on the NURBS die with the default motion (one trajectory sample per
#: cell), measured with ``resource.getrusage`` (ru_maxrss): 2,011 B at order 8, 1,372 at order 9, 1,210 at
#: order 10 (1.21 GB); a recipe sampled at ``motion.sample_hz`` adds about 720 B per extra sample
#: (die-hilbert5 at order 8: 834,596 samples, 601 MB)
BYTES_PER_CELL = 1200

# seed 000: L-system rules (axiom L)
_RULES = str.maketrans({"L": "+RF-LFL-FR+", "R": "-LF+RFR+FL-"})
# headings 0..3 counter-clockwise from +i
_STEPS = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)


def lsystem(order: int) -> str:
    """The L-system string of ``order`` with the ``L``/``R`` symbols removed (only ``F + -`` left)."""
    check_order(order)
    s = "L"
    for _ in range(order):
        s = s.translate(_RULES)
    return s.replace("L", "").replace("R", "")


def check_order(order: int) -> None:
    """Raise :class:`PathError` for an order < 1 or one whose path would not fit in memory."""
    if int(order) != order or order < 1:
        raise PathError(f"path.order: must be an integer >= 1, got {order}")
    if order > MAX_ORDER:
        cells = 4 ** int(order)
        gb = cells * BYTES_PER_CELL / 1e9
        raise PathError(f"path.order: {order} gives {cells:,} cells (about {gb:,.1f} GB of path and trajectory "
                        f"arrays), more than the {4 ** MAX_ORDER:,} cells of order {MAX_ORDER}")


def hilbert_cells(order: int) -> IntArray:
    """Cell indices visited by the Hilbert path of ``order``.

    Built by the curve's self-similarity rather than by reading the string of
    :func:`lsystem` (which takes ~10 ms at order 8): the path of order k + 1
    is four copies of the path of order k on a side s = 2^k, the first
    transposed, the second shifted by (0, s), the third by (s, s) and the last
    turned onto (2s - 1 - j, s - 1 - i).  This is the same sequence, cell for
    cell, as the turtle reading of the L-system (:func:`lsystem_cells`, kept
    as the reference the tests compare with), in O(4^n) numpy work.

    Returns
    -------
    cells : (4^order, 2) int - (i, j) of each cell in visiting order, starting at (0, 0);
        consecutive cells are 4-neighbours (a Hamiltonian path of the 2^n x 2^n grid).
    """
    check_order(order)
    n = 4 ** int(order)
    cells = np.zeros((n, 2), dtype=np.int64)
    m, s = 1, 1  # the first m cells hold the path of side s
    while m < n:
        c, q = cells[:m], cells[m:4 * m].reshape(3, m, 2)
        q[0] = c
        q[0, :, 1] += s
        q[1] = c
        q[1] += s
        q[2, :, 0] = (s - 1) - c[:, 1] + s
        q[2, :, 1] = (s - 1) - c[:, 0]
        c[:] = c[:, ::-1].copy()  # the first quarter is the transpose (written last: the others read c)
        m, s = 4 * m, 2 * s
    return cells


def lsystem_cells(order: int) -> IntArray:
    """The cells of :func:`hilbert_cells` read from the L-system string with a turtle.

    From cell (0, 0) facing +i, ``F`` one cell forward, ``+`` a left
    (counter-clockwise) quarter turn, ``-`` a right one.  The reference for
    :func:`hilbert_cells`; ~10 ms at order 8.

    Returns
    -------
    cells : (4^order, 2) int - (i, j) of each cell in visiting order.
    """
    s = np.frombuffer(lsystem(order).encode("ascii"), dtype=np.uint8)
    turn = (s == ord("+")).astype(np.int64) - (s == ord("-")).astype(np.int64)
    heading = np.cumsum(turn) % 4  # + is a left (counter-clockwise) turn
    steps = _STEPS[heading[s == ord("F")]]
    cells = np.zeros((steps.shape[0] + 1, 2), dtype=np.int64)
    np.cumsum(steps, axis=0, out=cells[1:])
    return cells


def generate(surface: "Surface", path: "PathSpec", tool: "ToolSpec") -> "Toolpath":
    """Hilbert path of ``path.order`` over the region: 2^n x 2^n cells, through the cell centres.

    ``path.spacing: surface`` places the cell boundaries at equal fractions of the
    region's mean surface length along each chart axis (:mod:`.spacing`), ``uv`` at
    equal chart steps; either way the measured cell sides go into the meta.
    """
    from .model import polyline_toolpath
    from .region import make_chart
    from .spacing import cell_sides_mm, check_mode, length_map, spread

    check_order(path.order)
    mode = check_mode(path)
    chart = make_chart(surface, path)
    (a0, b0), (a1, b1) = chart.box
    n = 2 ** path.order
    prepare = getattr(chart, "prepare", None)  # a mesh's caster built beside the layout (PlaneChart.prepare)
    if prepare is not None:
        prepare(n * n)
    mid = (np.arange(n) + 0.5) / n
    along_a = length_map(chart, (1.0, 0.0), (0.0, 1.0), (a0, a1), (b0, b1))
    along_b = length_map(chart, (0.0, 1.0), (1.0, 0.0), (b0, b1), (a0, a1))
    if mode == "surface":
        ac, bc = along_a.at_fraction(mid), along_b.at_fraction(mid)
    else:
        ac, bc = a0 + mid * (a1 - a0), b0 + mid * (b1 - b0)
    cells = hilbert_cells(path.order)
    chart_pts = np.column_stack([ac[cells[:, 0]], bc[cells[:, 1]]])
    if chart.polygon is not None:
        keep = chart.inside(chart_pts)
        chart_pts, cells = chart_pts[keep], cells[keep]
        if len(chart_pts) < 2:
            raise PathError(f"path.region.polygon_mm: holds fewer than 2 Hilbert cell centres at order {path.order}")
        chart_pts = link_inside(chart, cells, ac, bc, path.order)
    side_a, side_b = cell_sides_mm(chart, ac, bc)
    (sa, spread_a), (sb, spread_b) = spread(side_a), spread(side_b)
    cell = [float((a1 - a0) / n), float((b1 - b0) / n)] if mode == "uv" else \
        [along_a.total_mm / n, along_b.total_mm / n]
    return polyline_toolpath(chart, chart_pts, path, pattern="hilbert",
                             meta={"order": int(path.order), "cell_mm": cell, "spacing": mode,
                                   "spacing_mm": {"a": sa, "b": sb},
                                   "spacing_spread": _worst(spread_a, spread_b)})


def _worst(*spreads: float | None) -> float | None:
    """The largest spread measured, None when none was (JSON has no NaN)."""
    v = [s for s in spreads if s is not None]
    return max(v) if v else None


#: samples per cell side when checking that a link between two cell centres stays in the region
LINK_SAMPLES_PER_CELL = 16


def link_inside(chart, cells: IntArray, ac: np.ndarray, bc: np.ndarray, order: int) -> np.ndarray:
    """Chart points of the kept cells in Hilbert order, each link kept inside the region.

    A straight link that leaves the region (sampled at :data:`LINK_SAMPLES_PER_CELL`
    points per cell side) is replaced by the shortest walk through 4-neighbouring kept
    cells whose own links stay inside.  When the kept cells are not connected (a
    neck narrower than a cell) a trimmed face raises :class:`PathError` (raise
    ``path.order``) and a drawn polygon keeps the straight move.
    """
    from .region import segments_inside

    n = 2 ** order
    pts = np.column_stack([ac[cells[:, 0]], bc[cells[:, 1]]])
    if len(cells) < 2:
        return pts
    # each link sampled by its own length: sampling all at the longest jump's rate cost 8^order
    steps = np.maximum(np.abs(np.diff(cells, axis=0)).sum(axis=1), 1)
    ok = np.ones(len(steps), dtype=bool)
    for st in np.unique(steps):
        sel = np.flatnonzero(steps == st)
        ok[sel] = segments_inside(chart, pts[sel], pts[sel + 1], LINK_SAMPLES_PER_CELL * int(st))
    if ok.all():
        return pts
    from scipy.sparse import coo_matrix  # (imported only for a walk round a hole: 0.3 s)
    from scipy.sparse.csgraph import breadth_first_order

    # graph of kept cells: 4-neighbours whose centre-to-centre link stays inside
    node = -np.ones((n, n), dtype=np.int64)
    node[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
    rows, cols = [], []
    for di, dj in ((1, 0), (0, 1)):
        i, j = cells[:, 0] + di, cells[:, 1] + dj
        inb = (i < n) & (j < n)
        nb = np.where(inb, node[np.minimum(i, n - 1), np.minimum(j, n - 1)], -1)
        has = nb >= 0
        a, b = np.flatnonzero(has), nb[has]
        good = segments_inside(chart, pts[a], pts[b], LINK_SAMPLES_PER_CELL)
        rows.append(a[good])
        cols.append(b[good])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(2 * len(r)), (np.r_[r, c], np.r_[c, r])), shape=(len(cells),) * 2).tocsr()
    out = [pts[:1]]
    for k in range(len(cells) - 1):
        if ok[k]:
            out.append(pts[k + 1:k + 2])
            continue
        _, pred = breadth_first_order(graph, k + 1, directed=False, return_predecessors=True)
        if pred[k] < 0:
            if not getattr(chart, "trimmed", False):  # a drawn polygon: the straight move, as before
                out.append(pts[k + 1:k + 2])
                continue
            raise PathError(f"path: the trimmed face's Hilbert cells are not connected at order {order} "
                            "(a neck narrower than a cell); raise path.order")
        walk = []
        j = int(pred[k])
        while j >= 0:  # k -> ... -> k + 1 following the predecessors towards the root k + 1
            walk.append(j)
            j = int(pred[j])
        out.append(pts[walk])
    return np.concatenate(out)
