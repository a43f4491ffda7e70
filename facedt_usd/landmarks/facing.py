"""Which side of a surface a view shows, and whether a detected face is seen from outside.

The worst failure of the landmark step is a wrong face accepted silently: the inside of a head
seen through an opening, or a mesh whose normals point inwards, renders as a hollow face that a
2D detector reads as a mirrored face (its right eye on the subject's left eye). Two defences:

1. **Draw the outside.** :func:`piece_orientation` scores each connected piece's winding against
   its geometry: ``sum(area * n . (c_t - c)) / (area * rms radius)`` over its triangles (``n``
   the winding normal, ``c_t`` the triangle centroid, ``c`` the piece's area centroid). It is
   ``+1`` for a sphere wound outwards, ``-1`` wound inwards, positive for a face mask or an open
   head wound outwards (the surface bulges away from its centroid) and about 0 for a
   double-sided or flat piece (unknown). :func:`outward_triangles` reverses the winding of the
   pieces scoring below ``-threshold``, so the back-face-culled render shows the outside of every
   piece whose orientation is known (a mesh with flipped normals, a mirrored mesh), whatever its
   winding convention.
2. **Check the view.** :func:`check_view` refuses a detection that is not the outside of a face:
   the landmarks' convex hull must be mostly covered (``coverage``: a few interior fragments seen
   through a culled shell are not a face) by the front faces of pieces not known to be wound
   inwards (``inside``: the fraction of the hull's pixels showing a piece whose drawn winding
   scores below ``-threshold``, i.e. its inside; 0 when step 1 redrew them), the face must bulge
   towards the camera (``bulge``:
   the nose and mouth nearer than the jaw line, in outer-eye distances; seen from inside, a face
   is hollow and the order reverses) and the nose tip must stand out of the eye-mouth plane
   along the normal that the detection's own left/right gives (``handedness``: the normal
   ``(left eye - right eye) x (eyes - mouth)`` of the lifted points; a detection whose left and
   right are swapped relative to the head has it pointing into the head, the nose behind).

These are geometric facts of the render and the mesh, not of the detector, so they hold for any
registered detector and any face style.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from facedt_usd.landmarks.ibug import EYE_LEFT, EYE_RIGHT, JAW, MOUTH_INNER, MOUTH_OUTER, NOSE

__all__ = ["piece_orientation", "outward_triangles", "ViewCheck", "check_view"]

_CENTRE = np.concatenate([NOSE, MOUTH_OUTER, MOUTH_INNER])
_MOUTH = np.concatenate([MOUTH_OUTER, MOUTH_INNER])
_NOSE_TIP = 30


def piece_orientation(points: np.ndarray, triangles: np.ndarray,
                      pieces: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """Winding orientation score of every piece (see the module docstring).

    points : (n, 3); triangles : (t, 3) int; pieces : (t,) int piece id of each triangle,
    0..k-1; normals : (t, 3), optional, the triangles' unnormalized normals
    (``triangle_normals(points, triangles, normalize=False)``) when the caller has them.
    Returns (k,) float64 in [-1, 1] (0 for a piece of zero area).
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    pc = np.asarray(pieces, dtype=np.int64)
    k = int(pc.max()) + 1 if len(pc) else 0
    v0, v1, v2 = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    fn = np.cross(v1 - v0, v2 - v0) if normals is None else np.asarray(normals)
    area = np.linalg.norm(fn, axis=1)
    cen = (v0 + v1 + v2) / 3.0
    tot = np.bincount(pc, weights=area, minlength=k)
    safe = np.where(tot > 0, tot, 1.0)
    c = np.stack([np.bincount(pc, weights=area * cen[:, d], minlength=k) for d in range(3)],
                 axis=1) / safe[:, None]
    rel = cen - c[pc]
    num = np.bincount(pc, weights=(fn * rel).sum(axis=1), minlength=k)
    rms = np.sqrt(np.bincount(pc, weights=area * (rel * rel).sum(axis=1), minlength=k) / safe)
    score = num / np.maximum(safe * rms, 1e-300)
    return np.where(tot > 0, np.clip(score, -1.0, 1.0), 0.0)


def surface_facing(points: np.ndarray, triangles: np.ndarray, min_ratio: float):
    """(3,) unit direction the surface faces, or None: the area-weighted mean of the winding
    normals of ``triangles`` (t, 3) over ``points`` (n, 3), when its length is at least
    ``min_ratio`` of the total area. An open sheet faces one way (a front scan or a face mask:
    0.5-0.8; a hemisphere 0.5); a closed head faces every way (about 0) and gets None."""
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if not len(tri) or min_ratio <= 0:
        return None
    p = np.asarray(points, dtype=np.float64)
    n = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])  # 2 × area × normal
    total = float(np.linalg.norm(n, axis=1).sum())
    mean = n.sum(axis=0)
    length = float(np.linalg.norm(mean))
    if total <= 0 or length < min_ratio * total:
        return None
    return mean / length


def outward_triangles(points: np.ndarray, triangles: np.ndarray, pieces: np.ndarray,
                      threshold: float, normals: np.ndarray | None = None):
    """Triangles with the winding of inward pieces reversed.

    Returns (triangles (t, 3) int64, flipped (t,) bool, scores (k,) from
    :func:`piece_orientation`; ``normals`` as there). A piece is reversed when its score is
    below ``-threshold``.
    """
    tri = np.asarray(triangles, dtype=np.int64)
    scores = piece_orientation(points, tri, pieces, normals)
    flipped = scores[np.asarray(pieces, dtype=np.int64)] < -float(threshold)
    out = tri.copy()
    out[flipped] = out[flipped][:, ::-1]
    return out, flipped, scores


@dataclass(frozen=True)
class ViewCheck:
    """Result of :func:`check_view`.

    ok : the view shows the outside of a face (every conclusive check passed).
    figures : {"coverage", "inside", "bulge", "handedness"} float (NaN = not measurable).
    failed : names of the checks that failed, in order.
    reason : one sentence for messages ("" when ok).
    """

    ok: bool
    figures: dict = field(default_factory=dict)
    failed: tuple = ()
    reason: str = ""


def _hull_mask(points: np.ndarray, shape) -> np.ndarray:
    h, w = shape
    m = np.zeros((h, w), np.uint8)
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) >= 3:
        hull = cv2.convexHull(np.rint(pts).astype(np.int32))
        cv2.fillConvexPoly(m, hull, 1)
    return m.astype(bool)


def check_view(raster, detected: np.ndarray, refined: np.ndarray, found: np.ndarray,
               lifted: np.ndarray | None = None, inward: np.ndarray | None = None,
               min_coverage: float = 0.5, min_bulge: float = 0.0,
               min_handedness: float = -0.02, max_inside: float = 0.2) -> ViewCheck:
    """Is the detection the outside of a face? (module docstring, step 2)

    raster : the render the detector saw; detected : (68, 2) its points; refined : (68, 2) int
    pixels after the ring search with ``found`` (68,) bool; lifted : (68, 3) view-frame points
    of the lifted vertices (NaN = none), for the handedness check (skipped without it);
    inward : (t,) bool per drawn triangle (``raster.face_id`` indexes it): its piece, as drawn,
    is wound inwards (skipped without it). Thresholds: ``min_coverage`` fraction of the hull
    covered, ``max_inside`` fraction of it showing inward pieces; ``min_bulge`` and
    ``min_handedness`` in outer-eye distances.
    """
    det = np.asarray(detected, dtype=np.float64)
    figures = {"coverage": float("nan"), "inside": float("nan"), "bulge": float("nan"),
               "handedness": float("nan")}
    hull = _hull_mask(det, raster.face_id.shape)
    if hull.any():
        figures["coverage"] = float(raster.valid[hull].mean())
        if inward is not None:
            fid = raster.face_id[hull]
            fid = fid[fid >= 0]
            figures["inside"] = float(np.asarray(inward, bool)[fid].mean()) if len(fid) else 0.0
    eye_px = float(np.linalg.norm(det[36] - det[45]))
    eye = eye_px / float(raster.scale)  # outer-eye distance in view units
    if eye > 0:
        ref = np.asarray(refined, dtype=np.int64)
        z = np.full(len(ref), np.nan)
        ok = np.asarray(found, dtype=bool)
        z[ok] = raster.depth[ref[ok, 1], ref[ok, 0]]
        zc, zj = z[_CENTRE], z[JAW]
        if np.isfinite(zc).sum() >= 5 and np.isfinite(zj).sum() >= 5:
            figures["bulge"] = float((np.nanmedian(zc) - np.nanmedian(zj)) / eye)
        if lifted is not None:
            q = np.asarray(lifted, dtype=np.float64)
            groups = [q[g][np.isfinite(q[g]).all(axis=1)] for g in (EYE_RIGHT, EYE_LEFT, _MOUTH)]
            tip = q[_NOSE_TIP]
            if all(len(g) >= 2 for g in groups) and np.isfinite(tip).all():
                r, lf, m = (g.mean(axis=0) for g in groups)
                n = np.cross(lf - r, 0.5 * (r + lf) - m)
                nn = float(np.linalg.norm(n))
                if nn > 0:
                    plane = (r + lf + m) / 3.0
                    figures["handedness"] = float((tip - plane) @ (n / nn) / eye)
    failed = []
    if figures["coverage"] < min_coverage or not np.isfinite(figures["coverage"]):
        failed.append("coverage")
    if figures["inside"] > max_inside:
        failed.append("inside")
    if figures["bulge"] < min_bulge:
        failed.append("bulge")
    if figures["handedness"] < min_handedness:
        failed.append("handedness")
    why = {
        "coverage": f"only {figures['coverage']:.0%} of the face's outline is covered by the "
                    "mesh (fragments seen through a culled surface, not a face)",
        "inside": f"{figures['inside']:.0%} of the face's outline shows the inside of a surface "
                  "wound inwards (back faces of the skin)",
        "bulge": f"the face is hollow seen from here (nose and mouth {-figures['bulge']:.2f} "
                 "eye distances behind the jaw line): this is the inside of the surface",
        "handedness": "the detection's left and right disagree with the head (the nose tip lies "
                      f"{-figures['handedness']:.2f} eye distances behind the face's plane): "
                      "a mirrored face, seen from inside or from behind",
    }
    reason = "; ".join(why[f] for f in failed)
    return ViewCheck(ok=not failed, figures=figures, failed=tuple(failed), reason=reason)
