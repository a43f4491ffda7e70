"""Orthographic Z-buffer rasterizer (pure numpy).

The camera sits at +Z of the canonical frame and looks along -Z; +Y is up. Projection is
orthographic: pixel x (column) = ``X * scale + offset[0]``, pixel y (row) = ``-Y * scale +
offset[1]``; pixel centres are at integer coordinates (OpenCV convention), so pixel ``(r, c)``
covers ``[c - 0.5, c + 0.5] x [r - 0.5, r + 0.5]``.

Algorithm: every triangle's pixel bounding box gives candidate pixel centres, edge functions give
barycentrics (inside = all three >= 0), the nearest candidate per pixel wins (``np.maximum.at`` on
the depth buffer). Triangles are processed in chunks so the candidate arrays stay bounded whatever
the triangle sizes. Degenerate triangles (zero projected area) and triangles outside the window are
skipped. The shaded image uses smooth (area-weighted vertex) normals, a Lambert term and an ambient
term; an unwelded mesh therefore renders flat-shaded.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from facedt_usd.errors import MeshError
from facedt_usd.geometry import cross3, row_norms, take_rows, vertex_normals

__all__ = ["Raster", "render", "frame_of_box", "DEFAULT_LIGHT"]

log = logging.getLogger(__name__)

#: default light direction (towards the light), from the upper left front
DEFAULT_LIGHT = np.array([-0.3, 0.35, 1.0])
_AMBIENT = 0.18
_DEFAULT_ALBEDO = 0.85
_CHUNK = 1 << 21  # candidate pixels per chunk (bounded memory: ~100 MB of temporaries at most)


@dataclass(frozen=True, eq=False)
class Raster:
    """Result of :func:`render`.

    face_id : (H, W) int32
        Index into the ``triangles`` passed to :func:`render`; -1 = empty pixel.
    bary : (H, W, 3) float32
        Barycentric weights of the visible triangle's vertices (0 where empty).
    depth : (H, W) float32
        Canonical Z of the visible surface (larger = nearer); 0 where empty.
    normal : (H, W, 3) float32
        Unit canonical normal of the visible triangle; 0 where empty.
    image : (H, W) uint8
        Shaded grey image (what detectors see); 0 where empty.
    scale : float
        Pixels per canonical unit.
    offset : (2,) float64
        Pixel x = X * scale + offset[0]; pixel y = -Y * scale + offset[1].
    """

    face_id: np.ndarray
    bary: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    image: np.ndarray
    scale: float
    offset: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: pixels covered by a triangle."""
        return self.face_id >= 0

    @property
    def shape(self) -> tuple[int, int]:
        return self.face_id.shape

    def project(self, points) -> np.ndarray:
        """Canonical points (n, 3) (or (n, 2) X, Y) -> pixels (n, 2) float64 (x=col, y=row)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, np.shape(points)[-1])
        out = np.empty((len(p), 2))
        out[:, 0] = p[:, 0] * self.scale + self.offset[0]
        out[:, 1] = -p[:, 1] * self.scale + self.offset[1]
        return out

    def unproject(self, pixels) -> np.ndarray:
        """Pixel coordinates (n, 2) (x=col, y=row) -> canonical X, Y (n, 2) float64."""
        q = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        out = np.empty((len(q), 2))
        out[:, 0] = (q[:, 0] - self.offset[0]) / self.scale
        out[:, 1] = -(q[:, 1] - self.offset[1]) / self.scale
        return out


def _frame(points, triangles, resolution, margin, bounds):
    """Scale and offset mapping the window onto a square ``resolution`` image."""
    if bounds is None:
        if len(triangles):
            mask = np.zeros(len(points), bool)
            mask[triangles.ravel()] = True
            used = points[mask]
        else:
            used = points
        lo = used[:, :2].min(axis=0)
        hi = used[:, :2].max(axis=0)
        side = float(max(hi - lo))
        side = side if side > 0 else 1.0
        side *= 1.0 + 2.0 * margin
    else:
        (x0, y0), (x1, y1) = np.asarray(bounds, dtype=np.float64)
        lo = np.array([min(x0, x1), min(y0, y1)])
        hi = np.array([max(x0, x1), max(y0, y1)])
        side = float(max(hi - lo))
        if not np.isfinite(side) or side <= 0:
            raise MeshError(f"render bounds {bounds!r} enclose no area; pass (min, max) corners")
    centre = 0.5 * (lo + hi)
    scale = resolution / side
    # window [cx - side/2, cx + side/2] maps to [-0.5, resolution - 0.5]
    offset = np.array(
        [
            -0.5 + resolution / 2.0 - centre[0] * scale,
            -0.5 + resolution / 2.0 + centre[1] * scale,
        ]
    )
    return scale, offset


def frame_of_box(lo, hi, resolution: int = 512, margin: float = 0.05):
    """(scale, (2,) offset) of :func:`render`'s default framing of points whose bounding box
    is ``lo`` .. ``hi`` (3,) (or (2,)): the same numbers as framing the points themselves
    (min and max are exact), for a render of a copy of a mesh in the frame of the mesh."""
    box = np.array([np.asarray(lo, dtype=np.float64)[:2], np.asarray(hi, dtype=np.float64)[:2]])
    box = np.concatenate([box, np.zeros((2, 1))], axis=1)
    return _frame(box, np.zeros((0, 3), np.int64), int(resolution), margin, None)


def _edge_coefficients(p2):
    """Per-triangle affine barycentric functions in pixel space.

    p2 : (t, 3, 2) pixel coordinates -> coef (t, 3, 3) with lambda_i = a*x + b*y + c, and the
    signed doubled area (t,).
    """
    x0, y0 = p2[:, 0, 0], p2[:, 0, 1]
    x1, y1 = p2[:, 1, 0], p2[:, 1, 1]
    x2, y2 = p2[:, 2, 0], p2[:, 2, 1]
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    inv = 1.0 / np.where(area != 0, area, 1.0)
    coef = np.empty((len(p2), 3, 3))
    # lambda0 = edge(v1, v2, p) / area, etc.
    for i, (ja, jb) in enumerate(((1, 2), (2, 0), (0, 1))):
        xa, ya = p2[:, ja, 0], p2[:, ja, 1]
        xb, yb = p2[:, jb, 0], p2[:, jb, 1]
        coef[:, i, 0] = -(yb - ya) * inv
        coef[:, i, 1] = (xb - xa) * inv
        coef[:, i, 2] = ((yb - ya) * xa - (xb - xa) * ya) * inv
    return coef, area


def render(
    points,
    triangles,
    resolution: int = 512,
    margin: float = 0.05,
    albedo=None,
    light=None,
    cull_backfaces: bool = True,
    bounds=None,
    shade: bool = True,
    frame=None,
) -> Raster:
    """Rasterize a triangle mesh orthographically along -Z.

    Parameters
    ----------
    points : (n, 3) float
        Canonical points (+Y up, the face looks along +Z at the camera).
    triangles : (t, 3) int
        Vertex indices; counter-clockwise seen from the camera = front facing.
    resolution : int
        Output is ``resolution x resolution`` pixels.
    margin : float
        Default framing only: border added on each side, as a fraction of the larger extent.
    albedo : (t,) float, optional
        Per-triangle grey albedo in [0, 1] (default uniform 0.85).
    light : (3,) float, optional
        Direction towards the light (default :data:`DEFAULT_LIGHT`).
    cull_backfaces : bool
        Skip triangles facing away from the camera (normal Z <= 0).
    bounds : ((xmin, ymin), (xmax, ymax)), optional
        Canonical window to frame (the larger side fills the image, centred); default = bounding
        box of the points used by ``triangles``, made square, plus ``margin``.
    shade : bool
        Fill ``image`` (default); False leaves it black (a visibility render needs only the
        face ids, barycentrics and depths, and skips the vertex normals of every vertex).
    frame : (scale, (2,) offset), optional
        The pixel mapping itself (overrides ``bounds`` and ``margin``): a second render in the
        frame of an earlier one (``(raster.scale, raster.offset)``) maps every point to the
        same pixel position bit for bit.

    Returns
    -------
    Raster
    """
    pts = np.asarray(points, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    res = int(resolution)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
        raise MeshError("render needs finite (n, 3) points")
    if res < 1:
        raise MeshError(f"render resolution must be >= 1, got {resolution}")
    if len(tris) and (tris.min() < 0 or tris.max() >= len(pts)):
        raise MeshError(f"triangles index outside the {len(pts)} points")
    if frame is None:
        scale, offset = _frame(pts, tris, res, margin, bounds)
    else:
        scale, offset = float(frame[0]), np.asarray(frame[1], dtype=np.float64)

    face_id = np.full((res, res), -1, np.int32)
    depth = np.full(res * res, -np.inf)
    pix = np.empty((len(pts), 2))
    pix[:, 0] = pts[:, 0] * scale + offset[0]
    pix[:, 1] = -pts[:, 1] * scale + offset[1]
    # cull first: only triangles whose pixel box holds a pixel centre are set up (a dense mesh
    # has most triangles smaller than a pixel; every per-triangle figure below is computed
    # element-wise, so the subset gives the same numbers as the whole)
    cand, bx0, by0, w, h = _covering(pix, tris, res)
    sub = tris[cand]
    fn = cross3(pts[sub[:, 1]] - pts[sub[:, 0]], pts[sub[:, 2]] - pts[sub[:, 0]])
    if cull_backfaces:  # back faces never reach the Z-buffer: drop them before the set-up
        front = np.flatnonzero(fn[:, 2] > 0)
        cand, sub, fn = cand[front], sub[front], fn[front]
        bx0, by0, w, h = bx0[front], by0[front], w[front], h[front]
    coef, area = _edge_coefficients(pix[sub])
    idx = np.flatnonzero(np.abs(area) > 1e-12)
    if len(idx):
        zc = pts[:, 2][sub]  # (c, 3)
        _zbuffer(idx, w, h, bx0, by0, coef, zc, res, depth, face_id.reshape(-1))
    valid = face_id >= 0
    depth_img = np.where(valid.reshape(-1), depth, 0.0).reshape(res, res).astype(np.float32)

    bary = np.zeros((res, res, 3), np.float32)
    normal = np.zeros((res, res, 3), np.float32)
    image = np.zeros((res, res), np.uint8)
    rows, cols = np.nonzero(valid)
    if len(rows):
        lid = face_id[rows, cols]  # local: index into ``sub``
        c = coef[lid]  # (m, 3, 3)
        b = c[:, :, 0] * cols[:, None] + c[:, :, 1] * rows[:, None] + c[:, :, 2]
        b = np.clip(b, 0.0, None)
        b /= np.maximum(b[:, 0] + b[:, 1] + b[:, 2], 1e-12)[:, None]  # = b.sum(axis=1)
        bary[rows, cols] = b
        # the unit normals of the shown pixels' triangles only (element-wise: the same
        # numbers as normalizing every candidate's first)
        fl = take_rows(fn, lid)
        ln = row_norms(fl)
        normal[rows, cols] = fl / np.where(ln > 0, ln, 1.0)[:, None]
        fid = cand[lid]
        face_id[rows, cols] = fid.astype(np.int32)
        if shade:
            image[rows, cols] = _shade(pts, tris, fid, b, albedo, light)
    return Raster(face_id=face_id, bary=bary, depth=depth_img, normal=normal, image=image,
                  scale=float(scale), offset=offset)


def _covering(pix, tris, res):
    """Triangles whose clipped pixel box holds at least one pixel centre.

    pix : (n, 2) pixel positions; tris : (t, 3). Returns (candidate triangle ids (c,) int64,
    and per candidate: box origin x, y and width, height (c,) int64).
    """
    bx0 = np.full(len(tris), np.inf)
    bx1 = np.full(len(tris), -np.inf)
    by0 = np.full(len(tris), np.inf)
    by1 = np.full(len(tris), -np.inf)
    for k in range(3):
        px, py = pix[tris[:, k], 0], pix[tris[:, k], 1]
        np.minimum(bx0, px, out=bx0)
        np.maximum(bx1, px, out=bx1)
        np.minimum(by0, py, out=by0)
        np.maximum(by1, py, out=by1)
    bx0 = np.clip(np.ceil(bx0), 0, res)
    by0 = np.clip(np.ceil(by0), 0, res)
    bx1 = np.clip(np.floor(bx1), -1, res - 1)
    by1 = np.clip(np.floor(by1), -1, res - 1)
    cand = np.flatnonzero((bx1 >= bx0) & (by1 >= by0))
    w = (bx1[cand] - bx0[cand] + 1).astype(np.int64)
    h = (by1[cand] - by0[cand] + 1).astype(np.int64)
    return cand, bx0[cand].astype(np.int64), by0[cand].astype(np.int64), w, h


def _shade(pts, tris, fid, b, albedo, light):
    """(m,) uint8 Lambert + ambient grey of the pixels showing triangles ``fid`` (m,) at
    barycentrics ``b`` (m, 3), with smooth (area-weighted vertex) normals."""
    corners = tris[fid]  # (m, 3)
    need = np.zeros(len(pts), bool)
    need[corners.ravel()] = True
    # the normals of the shown vertices only: the triangles touching one, in their order (the
    # same sums as over every triangle, for those vertices)
    touch = tris[need[tris].any(axis=1)]
    vn = vertex_normals(pts, touch)
    sn = np.einsum("mk,mkd->md", b, vn[corners])
    sn /= np.maximum(row_norms(sn), 1e-12)[:, None]
    # two-sided shading: orient the shading normal towards the camera
    sn *= np.where(sn[:, 2] < 0, -1.0, 1.0)[:, None]
    lt = np.asarray(DEFAULT_LIGHT if light is None else light, dtype=np.float64)
    lt = lt / max(np.linalg.norm(lt), 1e-12)
    lam = np.clip(sn @ lt, 0.0, 1.0)
    alb = (
        np.full(len(fid), _DEFAULT_ALBEDO)
        if albedo is None
        else np.asarray(albedo, dtype=np.float64).reshape(-1)[fid]
    )
    shade = alb * (_AMBIENT + (1.0 - _AMBIENT) * lam)
    return np.clip(np.rint(shade * 255.0), 1, 255).astype(np.uint8)


def _zbuffer(idx, w, h, bx0, by0, coef, zc, res, depth, face_flat):
    """Fill ``depth`` and ``face_flat`` (res*res,) with the nearest triangle per pixel."""
    counts = w[idx] * h[idx]
    # split big triangles alone into their own chunk; group the rest
    csum = np.cumsum(counts)
    start = 0
    while start < len(idx):
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + _CHUNK, side="right"))
        stop = max(stop, start + 1)
        sel = idx[start:stop]
        if counts[start] > _CHUNK and stop == start + 1:
            _big_triangle(sel[0], w, h, bx0, by0, coef, zc, res, depth, face_flat)
        else:
            _chunk(sel, counts[start:stop], w, h, bx0, by0, coef, zc, res, depth, face_flat)
        start = stop


def _chunk(sel, cnt, w, h, bx0, by0, coef, zc, res, depth, face_flat):
    total = int(cnt.sum())
    owner = np.repeat(np.arange(len(sel)), cnt)
    first = np.cumsum(cnt) - cnt
    k = np.arange(total) - first[owner]
    t = sel[owner]
    ww = w[t]
    x = bx0[t] + k % ww
    y = by0[t] + k // ww
    _test(t, x, y, coef, zc, res, depth, face_flat)


def _big_triangle(t0, w, h, bx0, by0, coef, zc, res, depth, face_flat):
    rows_per = max(1, _CHUNK // int(w[t0]))
    for r0 in range(0, int(h[t0]), rows_per):
        nr = min(rows_per, int(h[t0]) - r0)
        yy, xx = np.mgrid[0:nr, 0 : int(w[t0])]
        x = (bx0[t0] + xx).ravel()
        y = (by0[t0] + r0 + yy).ravel()
        t = np.full(len(x), t0)
        _test(t, x, y, coef, zc, res, depth, face_flat)


def _test(t, x, y, coef, zc, res, depth, face_flat):
    # ``t`` never decreases along the candidates (triangles in index order, _chunk)
    xf = x.astype(np.float64)
    yf = y.astype(np.float64)
    # the six coefficients used, gathered one by one (not the whole (m, 3, 3) block)
    l0 = coef[t, 0, 0] * xf + coef[t, 0, 1] * yf + coef[t, 0, 2]
    l1 = coef[t, 1, 0] * xf + coef[t, 1, 1] * yf + coef[t, 1, 2]
    l2 = 1.0 - l0 - l1
    eps = -1e-9
    inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
    if not inside.any():
        return
    t = t[inside]
    z = zc[t, 0] * l0[inside] + zc[t, 1] * l1[inside] + zc[t, 2] * l2[inside]
    p = y[inside] * res + x[inside]
    np.maximum.at(depth, p, z)
    win = z >= depth[p]
    # ties: the highest triangle index wins (stable, deterministic); ``tw`` is already in
    # non-decreasing order, so a stable sort by pixel is the (pixel, triangle) order
    pw, tw = p[win], t[win]
    order = np.argsort(pw, kind="stable")
    face_flat[pw[order]] = tw[order].astype(np.int32)
