"""Per-shape review images: source and target, neutral and shape, front and three-quarter view.

Everything is drawn with the project's own rasterizer (:func:`facedt_usd.raster.render`) at a
small size. Speed comes from three things, none of which changes what a supervisor sees:

- **one proxy mesh per face and view**: the triangles that can show in the view window (a
  vertex inside it, or close enough to move into it, and not facing away from the camera by
  more than ``BACK_LIMIT``) are collapsed by vertex clustering on a grid of a couple of pixels
  (``cell_px``, 2 by default), cluster by cluster within each connected piece, so an eyelid
  never merges with the eyeball behind it and the lids' rest gap (several pixels) is kept. A
  48k-triangle head becomes a few thousand triangles that cover the same pixels; a shape moves the
  cluster centres through one sparse averaging matrix (``(c, n) @ (n, 3)``).
- **the neutral rendered once per face and view**, reused for every shape;
- **source tiles rendered once**, reused for every target.

Framing: per face and view one window, square, from the used landmarks' box (widened towards
the forehead and below the chin) or, without landmarks, the mesh's box; neutral and shapes of a
face share it. The heat map is the displacement magnitude (mm, world units) interpolated with
the raster's barycentrics, blended onto the shaded surface: a still surface stays grey, a
moving one takes the colour of the map (viridis) at its magnitude over the image's scale.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp

from facedt_usd.geometry import cross3, take_rows
from facedt_usd.mesh import row_norms, sorted_unique, unique_rows
from facedt_usd.raster import render

__all__ = ["ShapeFace", "FaceViews", "prepare_views", "shape_tiles", "compose_shape_image",
           "VIEWS", "nice_scale"]

log = logging.getLogger(__name__)

#: (name, yaw in degrees) of the views drawn for every shape
VIEWS = (("front", 0.0), ("three-quarter", 35.0))
#: triangles facing away from the camera more than this (unit normal Z) are left out of a view
BACK_LIMIT = -0.3
#: background grey of the tiles
BACKGROUND = 40
_HEADER = 24
_PASTE = 3   # pixels around the moving triangles that are re-rendered and pasted
_GUARD = 4   # extra rendered border (complete smooth normals at the pasted edge)
_STILL_PX = 0.5  # a cluster moving less than this (pixels) and not coloured is not redrawn
_ALPHA_FROM, _ALPHA_FULL = 0.04, 0.12  # heat colour from 4 % of the scale, opaque from 12 %
_BAR_W = 78


@dataclass(frozen=True, eq=False)
class ShapeFace:
    """One face as the shape review needs it (canonical frame of the face).

    name : str
    points : (n, 3) float64 canonical neutral points
    triangles : (t, 3) int64
    components : (n,) int64 connected-piece label of every vertex
    offsets : (s, n, 3) float64 canonical offsets of every shape (an array, or a sequence with
        ``shape``, ``len`` and ``[k]`` -> (n, 3) that makes them per shape)
    magnitude_mm : (s, n) float64 displacement magnitude of every vertex in mm (world units)
    landmark_points : (k, 3) float64 canonical points of the used landmarks (framing), k may be 0
    landmark_offsets : (s, k, 3) float64 their offsets in every shape (the framing holds them
        all: an open jaw stays in the picture), or None
    """

    name: str
    points: np.ndarray
    triangles: np.ndarray
    components: np.ndarray
    offsets: np.ndarray
    magnitude_mm: np.ndarray
    landmark_points: np.ndarray
    landmark_offsets: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class FaceViews:
    """Proxy meshes and neutral tiles of one face, one entry per view of :data:`VIEWS`.

    rotations : list of (3, 3) row-vector rotations (view points = canonical @ R)
    bounds : list of ((xmin, ymin), (xmax, ymax)) view windows
    average : list of (c, n) sparse matrices: cluster centre = average @ points
    triangles : list of (tc, 3) int64 proxy triangles (cluster indices)
    neutral : list of (res, res, 3) uint8 RGB neutral tiles
    centres : list of (c, 3) float64 neutral cluster centres in view coordinates
    pixels : list of (c, 2) float64 their pixels
    boxes : list of ((tc, 2), (tc, 2)) neutral pixel boxes (min, max) of the proxy triangles
    resolution : int
    """

    rotations: list
    bounds: list
    average: list
    triangles: list
    neutral: list
    centres: list
    pixels: list
    boxes: list
    resolution: int


def _yaw(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]).T


def _window(face: ShapeFace, rot: np.ndarray, reach: np.ndarray):
    """Square view window ((xmin, ymin), (xmax, ymax)) of a face in the view ``rot``."""
    if len(face.landmark_points) >= 8:
        q = face.landmark_points @ rot
        lo, hi = q[:, :2].min(0), q[:, :2].max(0)
        w, h = hi - lo
        if face.landmark_offsets is not None and len(face.landmark_offsets):
            qs = (face.landmark_points[None] + face.landmark_offsets) @ rot
            lo = np.minimum(lo, qs[:, :, :2].min(axis=(0, 1)))
            hi = np.maximum(hi, qs[:, :, :2].max(axis=(0, 1)))
        lo = lo - np.array([0.22 * w, 0.25 * h])  # sides, below the chin
        hi = hi + np.array([0.22 * w, 0.55 * h])  # sides, the forehead
    else:
        q = face.points[sorted_unique(face.triangles)] @ rot if len(face.triangles) else face.points
        lo, hi = q[:, :2].min(0), q[:, :2].max(0)
        pad = 0.05 * float(max(hi - lo))
        lo, hi = lo - pad, hi + pad
    side = float(max(hi - lo))
    side = side if side > 0 else 1.0
    c = 0.5 * (lo + hi)
    return ((c[0] - side / 2, c[1] - side / 2), (c[0] + side / 2, c[1] + side / 2)), side


def _proxy(face: ShapeFace, rot: np.ndarray, bounds, cell: float, reach: np.ndarray):
    """Clustered proxy of the triangles that can show in ``bounds``.

    Returns the (c, n) averaging matrix and the (tc, 3) cluster triangles.
    """
    q = face.points @ rot
    (x0, y0), (x1, y1) = bounds
    inside = ((q[:, 0] >= x0 - reach) & (q[:, 0] <= x1 + reach)
              & (q[:, 1] >= y0 - reach) & (q[:, 1] <= y1 + reach))
    tris = face.triangles
    # (a reduction over a 3-long axis and a 2-d fancy index are slow in numpy: spelled out,
    # the same values; the corners gathered as rows)
    keep = inside[tris[:, 0]] | inside[tris[:, 1]] | inside[tris[:, 2]]
    p = take_rows(q, tris[keep])
    fn = cross3(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ln = row_norms(fn)
    keep[np.flatnonzero(keep)] = fn[:, 2] >= BACK_LIMIT * np.maximum(ln, 1e-300)
    tris = tris[keep]
    verts = sorted_unique(tris)
    key = np.empty((len(verts), 4), np.int64)
    key[:, :3] = np.floor(q[verts] / cell).astype(np.int64)
    key[:, 3] = face.components[verts]
    _, cluster = unique_rows(key, return_inverse=True)
    cluster = cluster.reshape(-1)
    n_c = int(cluster.max()) + 1 if len(cluster) else 0
    counts = np.bincount(cluster, minlength=n_c).astype(np.float64)
    average = sp.csr_matrix((1.0 / counts[cluster], (cluster, verts)),
                            shape=(n_c, len(face.points)))
    lut = np.full(len(face.points), -1, np.int64)
    lut[verts] = cluster
    ct = lut[tris]
    ok = (ct[:, 0] != ct[:, 1]) & (ct[:, 1] != ct[:, 2]) & (ct[:, 0] != ct[:, 2])
    ct = ct[ok]
    # one triangle per cluster triple (first one kept, order preserved)
    _, first = unique_rows(np.sort(ct, axis=1), return_index=True)
    ct = ct[np.sort(first)]
    return average, ct


def prepare_views(face: ShapeFace, resolution: int = 160, cell_px: float = 2.0) -> FaceViews:
    """Windows, proxies and neutral tiles of a face for every view of :data:`VIEWS`."""
    reach = 0.0  # the longest offset of any shape (one shape at a time: no (s, n) temporaries)
    if face.offsets.shape[1]:
        for off in face.offsets:
            reach = max(reach, float(row_norms(off).max()))
    rots, bounds, avgs, tris, neutral, centres, extent, pixels = [], [], [], [], [], [], [], []
    for _, yaw in VIEWS:
        rot = _yaw(yaw)
        win, side = _window(face, rot, reach)
        avg, ct = _proxy(face, rot, win, cell_px * side / resolution, reach)
        rots.append(rot)
        bounds.append(win)
        avgs.append(avg)
        tris.append(ct)
        neutral.append(_tile(face.points @ rot, None, avg, ct, win, resolution, 1.0))
        c = (avg @ face.points) @ rot
        centres.append(c)
        px = _pixels(c, win, resolution)
        pixels.append(px)
        tp = px[ct]
        extent.append((tp.min(axis=1), tp.max(axis=1)))
    return FaceViews(rots, bounds, avgs, tris, neutral, centres, pixels, extent,
                     int(resolution))


def _viridis(v: np.ndarray) -> np.ndarray:
    """(m,) values in [0, 1] -> (m, 3) float RGB in [0, 1] (OpenCV's viridis)."""
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)
    lut = lut[:, 0, ::-1].astype(np.float64) / 255.0
    return lut[np.clip(np.rint(v * 255), 0, 255).astype(np.int64)]


def _shade(r, magnitude_c, ctris, scale_mm):
    """Colour a raster: (res, res, 3) uint8 RGB; magnitude_c (c,) mm per cluster or None."""
    res_h, res_w = r.face_id.shape
    out = np.full((res_h, res_w, 3), BACKGROUND, np.uint8)
    rows, cols = np.nonzero(r.valid)
    if not len(rows):
        return out
    grey = r.image[rows, cols].astype(np.float64) / 255.0
    if magnitude_c is None:
        out[rows, cols] = np.clip(np.rint(grey * 255), 0, 255).astype(np.uint8)[:, None]
        return out
    b = r.bary[rows, cols]
    m = np.einsum("mk,mk->m", b, magnitude_c[ctris[r.face_id[rows, cols]]])
    v = np.clip(m / max(scale_mm, 1e-12), 0.0, 1.0)
    a = _alpha(v)[:, None]
    shade = (0.25 + 0.75 * grey)[:, None]
    rgb = grey[:, None] * (1 - a) + _viridis(v) * shade * a
    out[rows, cols] = np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)
    return out


def _alpha(v):
    """Opacity of the heat colour at value v in [0, 1]: 0 below 4 %, 1 above 12 % of the scale."""
    return np.clip((v - _ALPHA_FROM) / (_ALPHA_FULL - _ALPHA_FROM), 0.0, 1.0)


def _tile(view_points, magnitude, average, ctris, bounds, res, scale_mm):
    """Render one whole tile: (res, res, 3) uint8 RGB; magnitude (n,) mm or None (grey)."""
    r = render(average @ view_points, ctris, resolution=res, bounds=bounds)
    return _shade(r, None if magnitude is None else average @ magnitude, ctris, scale_mm)


def _pixels(points, bounds, res):
    """(c, 3) view points -> (c, 2) pixel x (col), y (row) of a ``res`` tile of ``bounds``."""
    (x0, y0), (x1, y1) = bounds
    s = res / (x1 - x0)
    return np.stack([(points[:, 0] - x0) * s - 0.5, (y1 - points[:, 1]) * s - 0.5], axis=1)


def _update_tile(neutral_tile, neutral_c, shape_c, magnitude_c, ctris, bounds, res, scale_mm,
                 box):
    """Shape tile drawn by re-rendering only the window around what moves.

    neutral_c : (c, 2) neutral cluster pixels; shape_c : (c, 3) the shape's cluster centres in
    view coordinates.

    A cluster moves when it travels more than ``_STILL_PX`` pixels or takes a heat colour.
    Pixels farther than ``_PASTE`` pixels from every moving triangle are those of the neutral
    tile (nothing visible there changed); the window, widened by ``_GUARD`` pixels so the
    smooth normals near its edge are complete, is rendered on the same pixel grid with every proxy
    triangle that overlaps it and pasted back. ``box`` is the neutral pixel box of every proxy
    triangle, ((tc, 2) min, (tc, 2) max).
    """
    px_n = neutral_c  # neutral pixels, precomputed per view
    px_s = _pixels(shape_c, bounds, res)
    d = np.abs(px_s - px_n)  # (size-3 axis reductions are slow in numpy: spelled out)
    moving = (d[:, 0] > _STILL_PX) | (d[:, 1] > _STILL_PX) | (magnitude_c > _ALPHA_FROM * scale_mm)
    tile = neutral_tile.copy()
    if not moving.any():
        return tile
    tri_hot = np.flatnonzero(moving[ctris[:, 0]] | moving[ctris[:, 1]] | moving[ctris[:, 2]])
    p_n, p_s = px_n[ctris[tri_hot]], px_s[ctris[tri_hot]]
    lo = np.floor(np.minimum(p_n.min(axis=(0, 1)), p_s.min(axis=(0, 1)))).astype(int)
    hi = np.ceil(np.maximum(p_n.max(axis=(0, 1)), p_s.max(axis=(0, 1)))).astype(int)
    lo, hi = np.maximum(lo - _PASTE, 0), np.minimum(hi + _PASTE, res - 1)
    if (hi < lo).any():
        return tile
    g0 = lo - _GUARD
    side = int(max(hi - lo)) + 1 + 2 * _GUARD
    # triangles whose pixel box (the neutral one, the shape's for those that move; half a
    # pixel of slack for what moves less than _STILL_PX) meets the rendered square
    tmin, tmax = box[0].copy(), box[1].copy()
    tmin[tri_hot] = np.minimum(np.minimum(p_s[:, 0], p_s[:, 1]), p_s[:, 2])
    tmax[tri_hot] = np.maximum(np.maximum(p_s[:, 0], p_s[:, 1]), p_s[:, 2])
    lo_ok = tmax >= g0 - 1.0
    hi_ok = tmin <= g0 + side
    sel = lo_ok[:, 0] & lo_ok[:, 1] & hi_ok[:, 0] & hi_ok[:, 1]
    tris = ctris[sel]
    used = np.zeros(len(shape_c), bool)  # compact the vertices (a look-up, not a sort)
    used[tris.reshape(-1)] = True
    verts = np.flatnonzero(used)
    sub_tris = (np.cumsum(used) - 1)[tris]
    (x0, _), (x1, y1) = bounds
    pix = (x1 - x0) / res
    bx0 = x0 + (g0[0]) * pix
    by1 = y1 - (g0[1]) * pix
    sub_bounds = ((bx0, by1 - side * pix), (bx0 + side * pix, by1))
    r = render(shape_c[verts], sub_tris, resolution=side, bounds=sub_bounds)
    sub = _shade(r, magnitude_c[verts], sub_tris, scale_mm)
    a = lo - g0
    b = hi - g0 + 1
    tile[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1] = sub[a[1]:b[1], a[0]:b[0]]
    return tile


def shape_tiles(face: ShapeFace, views: FaceViews, k: int, scale_mm: float) -> list:
    """Tiles of shape ``k`` in every view: list of (res, res, 3) uint8 RGB."""
    out = []
    pts = face.points + face.offsets[k]
    for v, (rot, win, avg, ct) in enumerate(zip(views.rotations, views.bounds, views.average,
                                                views.triangles)):
        out.append(_update_tile(views.neutral[v], views.pixels[v], (avg @ pts) @ rot,
                                avg @ face.magnitude_mm[k], ct, win, views.resolution,
                                scale_mm, views.boxes[v]))
    return out


def nice_scale(value_mm: float) -> float:
    """The smallest of 1, 1.5, 2, 3, 4, 5, 6, 8 x 10^k mm at or above ``value_mm`` (>= 0.01)."""
    v = max(float(value_mm), 0.01)
    e = np.floor(np.log10(v))
    for m in (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0):
        if m * 10 ** e >= v * (1 - 1e-9):
            return float(m * 10 ** e)
    return float(10 ** (e + 1))


def _text(img, s, org, size=0.45, colour=(235, 235, 235)):
    cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, size, colour, 1, cv2.LINE_AA)


def _colour_bar(height: int, scale_mm: float) -> np.ndarray:
    bar = np.full((height, _BAR_W, 3), BACKGROUND, np.uint8)
    top, bottom = _HEADER + 10, height - 14
    v = np.linspace(1.0, 0.0, bottom - top)
    col = _viridis(v)
    a = _alpha(v)[:, None]
    col = 0.6 * (1 - a) + col * a
    bar[top:bottom, 8:24] = np.clip(np.rint(col * 255), 0, 255).astype(np.uint8)[:, None]
    for f in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = int(round(bottom - 1 - f * (bottom - top - 1)))
        bar[y, 24:29] = 235
        val = f * scale_mm
        _text(bar, f"{val:.3g}", (31, y + 4), 0.38)
    _text(bar, "mm", (8, top - 4), 0.4)
    return bar


def compose_shape_image(title: str, columns: list, rows: list, scales_mm: list) -> np.ndarray:
    """Grid of tiles with column titles, row (view) titles and colour bars.

    columns : list of column titles; rows : list of (view name, [tile per column]).
    scales_mm : one scale per pair of columns (a colour bar is drawn after each pair).
    Returns (H, W, 3) uint8 RGB.
    """
    res = rows[0][1][0].shape[0]
    n_col = len(columns)
    h = _HEADER * 2 + res * len(rows)
    pairs = [(2 * i, 2 * i + 1) for i in range(n_col // 2)]
    x_of = [c * res + (c // 2) * _BAR_W for c in range(n_col)]
    img = np.full((h, n_col * res + len(pairs) * _BAR_W, 3), BACKGROUND, np.uint8)
    _text(img, title[:90], (6, 17), 0.5)
    for c, name in enumerate(columns):
        _text(img, name, (x_of[c] + 6, _HEADER + 17), 0.42, (200, 200, 200))
    for r, (view, tiles) in enumerate(rows):
        y0 = 2 * _HEADER + r * res
        for c, t in enumerate(tiles):
            img[y0:y0 + res, x_of[c]:x_of[c] + res] = t
        cv2.rectangle(img, (0, y0 + res - 18), (8 + 8 * len(view), y0 + res - 1),
                      (BACKGROUND,) * 3, -1)
        _text(img, view, (4, y0 + res - 6), 0.38, (190, 190, 190))
    for (c0, c1), scale in zip(pairs, scales_mm):
        x = x_of[c1] + res
        img[_HEADER:, x:x + _BAR_W] = _colour_bar(h, scale)[_HEADER:]
        img[2 * _HEADER:, x_of[c1]] = BACKGROUND + 30  # neutral | shape separator
    return img
