"""The landmark step of a dense face: detection on a decimated copy, the lift in windows.

Used by :func:`facedt_usd.landmarks.locate.locate_landmarks` above
``LandmarkConfig.detect_max_triangles`` triangles (docs/landmarks.md "Dense faces"):

* :func:`drawing` builds the copy (:func:`proxy.decimate`), orients its pieces by the full
  mesh's pieces (:func:`facing.piece_orientation` on the copy's triangles, each labelled with
  the piece of the mesh triangle it came from) and picks the skin (the piece of largest copy
  area); :func:`view_frame` frames the copy's render as the mesh's would be in the axis
  views (the same pixel for every point);
* :func:`window_render` renders the full mesh in the frame of the copy's render on the
  pixels of a mask only (the triangles whose pixel box holds one of them:
  :func:`proxy.window_triangles`): on those pixels it is the full render, elsewhere empty;
* :func:`lift_mask`, :func:`region_boxes` give those windows.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from facedt_usd.landmarks.facing import piece_orientation
from facedt_usd.landmarks.proxy import Proxy, bounds, box_mask, columns, decimate, triangle_boxes
from facedt_usd.mesh import triangle_normals
from facedt_usd.raster import Raster, frame_of_box, render

__all__ = ["Drawing", "drawing", "window_render", "view_boxes", "view_frame", "lift_mask",
           "region_boxes", "in_boxes", "copy_raster"]

log = logging.getLogger(__name__)

_REGION_POINTS = {"eye_right": tuple(range(36, 42)), "eye_left": tuple(range(42, 48)),
                  "mouth": tuple(range(48, 68))}


@dataclass(frozen=True, eq=False)
class Drawing:
    """What the detection renders draw, and the full mesh's counterpart.

    points : (m, 3) the copy's points (canonical); tris : (d, 3) the copy's drawn triangles,
    inward pieces reversed; inward : (d,) bool their piece, as drawn, is wound inwards;
    origin : (d,) int64 the mesh triangle each drawn copy triangle came from;
    oriented : (T, 3) the mesh's triangles, inward pieces reversed; full_tris : (D, 3) the
    mesh's drawn triangles (``oriented`` where ``triangle_mask``); skin_piece : int the
    mesh piece of largest (copy) area, skin_mask (T,) bool its triangles; row_of : (T,) int64
    the row of ``full_tris`` of each mesh triangle (-1: not drawn), None when every triangle
    is drawn in order; box : ((3,), (3,)) the bounding box of the drawn mesh vertices
    (canonical: :func:`view_frame`); cols : the mesh triangles' corner columns
    (:func:`proxy.columns`); proxy : the :class:`Proxy`.
    """

    points: np.ndarray
    tris: np.ndarray
    inward: np.ndarray
    origin: np.ndarray
    oriented: np.ndarray
    full_tris: np.ndarray
    skin_piece: int
    skin_mask: np.ndarray
    row_of: np.ndarray | None
    box: tuple
    cols: tuple
    proxy: Proxy


def drawing(mesh, pts, triangle_mask, config, render_config) -> Drawing:
    """The :class:`Drawing` of ``mesh`` at canonical ``pts`` (n, 3); ``triangle_mask`` (T,)
    bool or None as for :func:`locate_landmarks`."""
    used = mesh.used_vertices
    lo, hi = bounds(pts if used.all() else pts[used])
    extent = float((hi - lo).max())
    if triangle_mask is None:
        box = (lo, hi)
    else:  # the drawn triangles' corners frame the detection render
        drawn = np.zeros(mesh.n_points, dtype=bool)
        drawn[mesh.triangles[np.asarray(triangle_mask, dtype=bool)].ravel()] = True
        box = bounds(pts[drawn]) if drawn.any() else (lo, hi)
    cell = max(extent, 1e-300) * float(config.detect_cell) / float(render_config.resolution)
    cols = columns(mesh.triangles)
    prox = decimate(pts, mesh.triangles, mesh.components, used, cell, cols)
    tc = mesh.triangle_components
    piece = tc[prox.origin]
    normals = triangle_normals(prox.points, prox.triangles, normalize=False)
    n_pieces = int(tc.max()) + 1
    scores = np.zeros(n_pieces)
    if len(piece):
        s = piece_orientation(prox.points, prox.triangles, piece, normals)
        scores[:len(s)] = s
    thr = config.inward_orientation if config.redraw_inward else np.inf
    flip_piece = scores < -float(thr)
    flipped = flip_piece[piece]
    ptris = prox.triangles.copy()
    ptris[flipped] = ptris[flipped][:, ::-1]
    inward_t = (scores[piece] * np.where(flipped, -1.0, 1.0)) < -config.inward_orientation
    if flip_piece.any():
        full_flip = flip_piece[tc]
        oriented = mesh.triangles.copy()
        oriented[full_flip] = oriented[full_flip][:, ::-1]
        log.info("%s: %d triangles on pieces wound inwards are drawn reversed (their outside)",
                 mesh.name, int(full_flip.sum()))
    else:
        oriented = mesh.triangles
    area = np.bincount(piece, weights=np.linalg.norm(normals, axis=1), minlength=n_pieces)
    skin = int(np.argmax(area))
    if triangle_mask is not None:
        tm = np.asarray(triangle_mask, dtype=bool)
        keep = tm[prox.origin]
        full_tris = oriented[tm]
        row_of = np.where(tm, np.cumsum(tm) - 1, -1)
        origin = row_of[prox.origin[keep]]  # rows of full_tris
    else:
        keep = np.ones(len(piece), dtype=bool)
        full_tris = oriented
        row_of = None
        origin = prox.origin
    log.info("%s: detected on a decimated copy (%d of %d triangles, cell %.3g)", mesh.name,
             len(ptris), len(mesh.triangles), cell)
    return Drawing(points=prox.points, tris=ptris[keep], inward=inward_t[keep], origin=origin,
                   oriented=oriented, full_tris=full_tris, skin_piece=skin,
                   skin_mask=tc == skin,
                   row_of=row_of, box=box, cols=cols, proxy=prox)


def view_frame(drawing_: Drawing, rot, resolution: int, margin: float):
    """The frame (scale, offset) the full mesh's render would have in the view ``rot`` (3, 3),
    when the view turns the axes onto the axes (the axis views: the box is the canonical
    box's, permuted and mirrored); None for other views (the copy frames itself)."""
    r = np.asarray(rot, dtype=np.float64)
    if not (np.isin(r, (-1.0, 0.0, 1.0)).all() and (np.abs(r).sum(axis=0) == 1).all()):
        return None
    lo, hi = (np.asarray(x, dtype=np.float64) for x in drawing_.box)
    vlo, vhi = np.empty(3), np.empty(3)
    for j in range(3):
        i = int(np.flatnonzero(r[:, j])[0])
        vlo[j], vhi[j] = (lo[i], hi[i]) if r[i, j] > 0 else (-hi[i], -lo[i])
    return frame_of_box(vlo, vhi, resolution, margin)


def copy_raster(raster: Raster, origin: np.ndarray) -> Raster:
    """The copy's render with its ``face_id`` naming the drawn mesh triangle each copy
    triangle came from (``origin`` (d,)): what the result and the review carry."""
    fid = np.where(raster.face_id >= 0, origin[np.maximum(raster.face_id, 0)], -1)
    return Raster(face_id=fid.astype(np.int32), bary=raster.bary, depth=raster.depth,
                  normal=raster.normal, image=raster.image, scale=raster.scale,
                  offset=raster.offset)


def window_render(view_pts, tris, like: Raster, need: np.ndarray, sel: np.ndarray,
                  subset=None) -> Raster:
    """The render of ``tris`` (D, 3) at ``view_pts`` (n, 3) in the frame of ``like``, on the
    pixels ``need`` (H, W) bool only; empty elsewhere (no shading).

    sel : (k,) int64 rows of ``tris`` that may cover a pixel of ``need``
    (:func:`proxy.window_triangles`); subset : (D,) bool, optional: only these rows are
    drawn (``face_id`` still indexes ``tris``). On the ``need`` pixels every figure equals
    that of the whole render (the triangles left out cover no pixel centre there).
    """
    res = like.face_id.shape[0]
    if subset is not None:
        sel = sel[np.asarray(subset, dtype=bool)[sel]]
    r = render(view_pts, tris[sel], resolution=res, frame=(like.scale, like.offset),
               shade=False)
    show = need & (r.face_id >= 0)
    fid = np.full((res, res), -1, dtype=np.int32)
    fid[show] = sel[r.face_id[show]].astype(np.int32)
    bary = np.zeros((res, res, 3), np.float32)
    normal = np.zeros((res, res, 3), np.float32)
    bary[show] = r.bary[show]
    normal[show] = r.normal[show]
    return Raster(face_id=fid, bary=bary, depth=np.where(show, r.depth, 0.0).astype(np.float32),
                  normal=normal, image=np.zeros((res, res), np.uint8), scale=r.scale,
                  offset=r.offset)


def view_boxes(mesh, view_pts, like: Raster, cols: tuple | None = None) -> np.ndarray:
    """(4, T) pixel boxes of ``mesh.triangles`` at ``view_pts`` in the frame of ``like``
    (``cols``: :func:`proxy.columns` of them, if the caller has them)."""
    return triangle_boxes(like.project(view_pts), mesh.triangles, like.shape, cols)


def lift_mask(shape, detected, radius: int, lip_radius: float = 0.0) -> np.ndarray:
    """(H, W) bool: the pixels the ring search and the lip-edge rule read: ``radius`` (+1)
    pixels round each finite point of ``detected`` (k, 2), and ``lip_radius`` (+2) round
    each outer-lip point (48-59) when given."""
    d = np.asarray(detected, dtype=np.float64)
    ok = np.isfinite(d).all(axis=1)
    boxes = [(x - radius - 1.0, y - radius - 1.0, x + radius + 1.0, y + radius + 1.0)
             for x, y in d[ok]]
    if lip_radius > 0 and len(d) >= 60:
        g = float(lip_radius) + 2.0
        boxes += [(x - g, y - g, x + g, y + g) for x, y in d[48:60][ok[48:60]]]
    return box_mask(shape, boxes)


def region_boxes(detected, grow: float, pad: float = 0.0) -> list:
    """(x0, y0, x1, y1) pixel box of each eye's and the mouth's detected points grown by
    ``grow`` x its width (plus ``pad`` pixels) on every side; regions with a non-finite point
    are left out."""
    d = np.asarray(detected, dtype=np.float64)
    out = []
    for members in _REGION_POINTS.values():
        q = d[list(members)]
        if not np.isfinite(q).all():
            continue
        (x0, y0), (x1, y1) = q.min(axis=0), q.max(axis=0)
        g = float(grow) * float(x1 - x0) + float(pad)
        out.append((x0 - g, y0 - g, x1 + g, y1 + g))
    return out


def in_boxes(pix: np.ndarray, boxes) -> np.ndarray:
    """(n,) bool: pixel positions ``pix`` (n, 2) inside any of ``boxes``."""
    inside = np.zeros(len(pix), dtype=bool)
    for x0, y0, x1, y1 in boxes:
        inside |= (pix[:, 0] >= x0) & (pix[:, 0] <= x1) & (pix[:, 1] >= y0) & (pix[:, 1] <= y1)
    return inside
