"""A decimated copy of a dense face for the landmark step's detection (issue 15, item 2).

A 512-pixel render shows a few hundred thousand pixels: the 548k bench head has about four
triangles per covered pixel, twenty round the eyes and the mouth, so rendering, orienting and
checking every one of them is work the detector never sees. Above
``LandmarkConfig.detect_max_triangles`` triangles, the view search, the detection image, the
piece orientation (:func:`facing.piece_orientation`) and the view check run on a
vertex-clustering copy of the face (:func:`decimate`): the points fall in cubic cells of
``LandmarkConfig.detect_cell`` pixels of the render (the face's largest extent taken as
``RenderConfig.resolution`` pixels), each cell's vertices of one connected piece become one
vertex at their mean, and the triangles whose three corners land in three cells are kept once
each. Cells never mix pieces, so an eyeball stays apart from the lids and every copy triangle
names the mesh triangle it came from (its piece, its inclusion in a ``triangle_mask``).

What must be exact stays on the full mesh (docs/landmarks.md "Dense faces"): the ring search
and the lift (inverse Z-buffer) read a full-resolution render of the chosen view restricted to
windows round the detected points (:func:`window_triangles` picks the triangles that can
cover them from their pixel boxes, :func:`triangle_boxes`); the eye / mouth correction renders
the skin and finds its loops in windows round the eyes and the mouth only. The returned vertex
ids are the full mesh's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Proxy", "decimate", "window_triangles", "triangle_boxes", "box_mask",
           "bounds", "columns"]

@dataclass(frozen=True, eq=False)
class Proxy:
    """The decimated copy.

    points : (m, 3) float64 the cells' mean points
    triangles : (p, 3) int64 into ``points``, the winding of the triangle they came from
    origin : (p,) int64 the full mesh's triangle each one came from (the lowest index of those
        landing on the same three cells in the same turn)
    cluster : (n,) int64 the copy vertex of every full vertex (-1: unused vertex)
    """

    points: np.ndarray
    triangles: np.ndarray
    origin: np.ndarray
    cluster: np.ndarray


def _rank(keys: np.ndarray, size: int) -> np.ndarray:
    """Dense rank of non-negative int ``keys`` (< ``size``) among the distinct keys:
    ``np.unique(keys, return_inverse=True)[1]``, with no sort (a table of ``size``)."""
    seen = np.zeros(size, dtype=bool)
    seen[keys] = True
    rank = np.cumsum(seen, dtype=np.int32 if size < 2 ** 31 else np.int64)
    return rank[keys].astype(np.int64) - 1


def bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((3,) min, (3,) max) of ``points`` (n, 3), column by column (a reduction over the
    first axis of an (n, 3) array takes ~8x longer; min and max are exact either way)."""
    p = np.asarray(points)
    return (np.array([p[:, d].min() for d in range(3)]),
            np.array([p[:, d].max() for d in range(3)]))


def columns(triangles: np.ndarray) -> tuple:
    """The three corner columns of ``triangles`` (t, 3), each contiguous (t,) int64 (a
    gather through a contiguous index array is ~2x faster than through a strided one)."""
    tri = np.asarray(triangles, dtype=np.int64)
    return tuple(np.ascontiguousarray(tri[:, k]) for k in range(3))


def decimate(points: np.ndarray, triangles: np.ndarray, components: np.ndarray,
             used: np.ndarray, cell: float, cols: tuple | None = None) -> Proxy:
    """Vertex clustering of ``points`` (n, 3) / ``triangles`` (t, 3) in cubes of side ``cell``.

    components : (n,) int64 piece of every vertex (cells never mix pieces); used : (n,) bool
    vertices some triangle references; cols : :func:`columns` of ``triangles``, if the caller
    has them. Deterministic: cells are numbered in the order of their (x, y, z, piece) key,
    the kept triangles in the order of the triangle they came from.
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    n = len(p)
    every = bool(used.all())
    idx = np.arange(n) if every else np.flatnonzero(used)
    q = p if every else p[idx]
    lo, _ = bounds(q)
    g = [np.floor((q[:, d] - lo[d]) / float(cell)).astype(np.int64) for d in range(3)]
    span = [int(x.max()) + 1 for x in g]
    flat = (g[0] * span[1] + g[1]) * span[2] + g[2]
    n_cells = span[0] * span[1] * span[2]
    comp = components if every else components[idx]
    pieces = int(comp.max()) + 1
    if n_cells <= 1 << 26:  # a table of the cells (64 MB at most), then of (cell, piece)
        occ = _rank(flat, n_cells)
        if (int(occ.max()) + 1) * pieces <= 1 << 26:
            inv = _rank(occ * pieces + comp, (int(occ.max()) + 1) * pieces)
        else:
            inv = np.unique(occ * pieces + comp, return_inverse=True)[1]
    else:  # a very fine cell: sort the keys
        inv = np.unique(flat * pieces + comp, return_inverse=True)[1]
    inv = inv.reshape(-1)
    m = int(inv.max()) + 1
    cluster = np.full(n, -1, dtype=np.int64)
    cluster[idx] = inv
    cnt = np.bincount(inv, minlength=m).astype(np.float64)
    cp = np.stack([np.bincount(inv, weights=q[:, d], minlength=m) for d in range(3)],
                  axis=1) / cnt[:, None]
    t0, t1, t2 = columns(tri) if cols is None else cols
    c32 = cluster.astype(np.int32)  # the corners' cells gathered as int32 (half the bytes)
    a, b, c = c32.take(t0), c32.take(t1), c32.take(t2)
    keep = np.flatnonzero((a != b) & (b != c) & (c != a))
    a, b, c = (x[keep].astype(np.int64) for x in (a, b, c))
    # the same three cells in the same turn are one triangle: rotate the smallest first
    first = np.where((a < b) & (a < c), 0, np.where(b < c, 1, 2))
    r0 = np.choose(first, (a, b, c))
    r1 = np.choose(first, (b, c, a))
    r2 = np.choose(first, (c, a, b))
    if m < 2 ** 21:
        _, at = np.unique((r0 * m + r1) * m + r2, return_index=True)
    else:  # cells too many for one int64 key
        _, at = np.unique(np.stack([r0, r1, r2], axis=1), axis=0, return_index=True)
    at = np.sort(at)
    out = np.stack([a[at], b[at], c[at]], axis=1)
    return Proxy(points=cp, triangles=out, origin=keep[at], cluster=cluster)


def box_mask(shape, boxes) -> np.ndarray:
    """(H, W) bool: the pixels of any of ``boxes``, each (x0, y0, x1, y1) in pixels
    (inclusive; parts outside the image are left out)."""
    h, w = shape
    mask = np.zeros((h, w), dtype=bool)
    for x0, y0, x1, y1 in boxes:
        c0, c1 = max(int(np.ceil(x0)), 0), min(int(np.floor(x1)), w - 1)
        r0, r1 = max(int(np.ceil(y0)), 0), min(int(np.floor(y1)), h - 1)
        if c1 >= c0 and r1 >= r0:
            mask[r0:r1 + 1, c0:c1 + 1] = True
    return mask


def triangle_boxes(pix: np.ndarray, triangles: np.ndarray, shape,
                   cols: tuple | None = None) -> np.ndarray:
    """(4, t) int32 pixel-centre box of every triangle: first and last column, first and last
    row, clipped to the image (first > last: covers no pixel centre of the image).

    pix : (n, 2) pixel positions of the points; triangles : (t, 3); shape : (H, W); cols :
    :func:`columns` of ``triangles``, if the caller has them. The box of a triangle is
    ``[min ceil, max floor]`` of its corners, clipped; the corners' rounded and clipped
    positions are taken once per point (int32), then gathered per triangle.
    """
    h, w = shape
    cols = columns(triangles) if cols is None else cols
    out = np.empty((4, len(cols[0])), dtype=np.int32)
    for axis, size, row in ((0, w, 0), (1, h, 2)):
        v = pix[:, axis]
        lo = np.clip(np.ceil(v), 0, size).astype(np.int16 if size < 2 ** 15 else np.int32)
        hi = np.clip(np.floor(v), -1, size - 1).astype(lo.dtype)
        # ``take`` gathers ~1.4x faster than fancy indexing (the same values)
        np.minimum(np.minimum(lo.take(cols[0]), lo.take(cols[1])), lo.take(cols[2]),
                   out=out[row], casting="unsafe")
        np.maximum(np.maximum(hi.take(cols[0]), hi.take(cols[1])), hi.take(cols[2]),
                   out=out[row + 1], casting="unsafe")
    return out


def window_triangles(boxes: np.ndarray, *needs: np.ndarray) -> list:
    """For each ``need`` (H, W) bool, the (k,) int64 triangles whose pixel-centre box
    (:func:`triangle_boxes`) holds one of its pixels: every triangle that can cover one of
    those pixels, so a render of these alone equals the render of all of them there.

    The boxes are looked up once in a summed-area table holding every mask's counts, 16
    bits a mask in one int64 (1 to 3 masks); a box of 65536 pixels or more (whose count
    could overflow its field) is taken for every mask.
    """
    if not 1 <= len(needs) <= 3:
        raise ValueError("window_triangles takes 1 to 3 masks")
    h, w = needs[0].shape
    cum = np.zeros((h + 1, w + 1), dtype=np.int64)
    for k, need in enumerate(needs):
        cum[1:, 1:] += np.cumsum(np.cumsum(need, axis=0, dtype=np.int64), axis=1) << (16 * k)
    # first the boxes whose first pixel lies within the widest box of a wanted pixel (one
    # gather per triangle), then the table on those alone
    c0, c1, r0, r1 = boxes
    ok = (c1 >= c0) & (r1 >= r0)
    span = int(max((c1 - c0).max(initial=0), (r1 - r0).max(initial=0), 0))
    if span < max(h, w):
        ys, xs = np.nonzero(np.logical_or.reduce(needs))
        # the box origins that can reach a wanted pixel (y, x): rows y - span .. y, columns
        # x - span .. x (a difference table, summed)
        near = np.zeros((h + 1, w + 1), dtype=np.int64)
        np.add.at(near, (np.clip(ys - span, 0, h), np.clip(xs - span, 0, w)), 1)
        np.add.at(near, (np.clip(ys - span, 0, h), xs + 1), -1)
        np.add.at(near, (ys + 1, np.clip(xs - span, 0, w)), -1)
        np.add.at(near, (ys + 1, xs + 1), 1)
        reach = np.cumsum(np.cumsum(near, axis=0), axis=1)[:h, :w] > 0
        first = np.flatnonzero(ok)
        first = first[reach[np.minimum(r0[first], h - 1), np.minimum(c0[first], w - 1)]]
    else:
        first = np.flatnonzero(ok)
    c0, c1, r0, r1 = (x[first].astype(np.int64) for x in boxes)
    ok = np.ones(len(first), dtype=bool)
    flat = cum.reshape(-1)
    a = r0 * (w + 1)
    b = (np.maximum(r1, r0 - 1) + 1) * (w + 1)
    c = np.maximum(c1, c0 - 1) + 1
    hits = flat[b + c] - flat[a + c] - flat[b + c0] + flat[a + c0]
    big = (c1 - c0 + 1) * (r1 - r0 + 1) >= 1 << 16
    return [first[(((hits >> (16 * k)) & 0xFFFF) > 0) | big] for k in range(len(needs))]
