"""Canonical frame: every face is processed in one orientation and scale.

Canonical space is right-handed, +Y up, the face looking at the camera along +Z, centred on the
bounding box of the mesh and scaled so that its larger extent in X/Y is 2 (it fits [-1, 1]²).
The transform from a mesh's local point space to canonical space is one 4×4 similarity
(row-vector convention as in USD: ``p_canonical = [p_local, 1] @ matrix``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facedt_usd.errors import MeshError, UsageError

__all__ = ["CanonicalFrame", "canonical_frame", "rotation_to_canonical", "parse_direction",
           "frontal_turn", "turned"]

_AXES = {
    "+X": (1, 0, 0), "-X": (-1, 0, 0), "+Y": (0, 1, 0),
    "-Y": (0, -1, 0), "+Z": (0, 0, 1), "-Z": (0, 0, -1),
}


def parse_direction(value) -> np.ndarray:
    """A direction given as ``"+Z"``/``"-Y"``/... or three numbers -> (3,) float64 unit vector."""
    if isinstance(value, str):
        key = value.strip().upper()
        if key in ("X", "Y", "Z"):
            key = "+" + key
        if key not in _AXES:
            raise UsageError(f"direction {value!r} is not one of {', '.join(_AXES)} or x,y,z")
        return np.asarray(_AXES[key], dtype=np.float64)
    v = np.asarray(value, dtype=np.float64).ravel()
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) == 0:
        raise UsageError(f"direction {value!r} must be three finite numbers, not all zero")
    return v / np.linalg.norm(v)


def rotation_to_canonical(up: np.ndarray, front: np.ndarray) -> np.ndarray:
    """(3, 3) rotation R (row-vector convention, ``v_c = v @ R``) taking ``up`` to +Y and
    ``front`` to +Z. ``front`` is made orthogonal to ``up`` first."""
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    f = np.asarray(front, dtype=np.float64)
    f = f - up * (f @ up)
    if np.linalg.norm(f) < 1e-9:
        raise UsageError("the front direction is parallel to the up axis")
    f = f / np.linalg.norm(f)
    x = np.cross(up, f)
    # columns of the world->canonical matrix in column convention are rows x, up, f
    m = np.stack([x, up, f])  # canonical = m @ v
    return m.T  # row convention: v @ m.T


@dataclass(frozen=True)
class CanonicalFrame:
    """Similarity from a mesh's local point space to canonical space.

    Attributes
    ----------
    matrix : (4, 4) float64
        ``[p_local, 1] @ matrix`` = canonical point.
    scale : float
        Canonical units per local unit (uniform part of ``matrix``; local-to-world may add
        its own scale, included here).
    """

    matrix: np.ndarray
    scale: float

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) local points -> (n, 3) canonical points."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.matrix[:3, :3] + self.matrix[3, :3]

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) canonical points -> (n, 3) local points."""
        inv = np.linalg.inv(self.matrix)
        return np.asarray(points, dtype=np.float64) @ inv[:3, :3] + inv[3, :3]

    def vectors_to_local(self, vectors: np.ndarray) -> np.ndarray:
        """(n, 3) canonical offsets -> (n, 3) local offsets (linear part only)."""
        return np.asarray(vectors, dtype=np.float64) @ np.linalg.inv(self.matrix[:3, :3])

    def vectors_to_canonical(self, vectors: np.ndarray) -> np.ndarray:
        """(n, 3) local offsets -> (n, 3) canonical offsets."""
        return np.asarray(vectors, dtype=np.float64) @ self.matrix[:3, :3]


def canonical_frame(
    points: np.ndarray,
    local_to_world: np.ndarray | None = None,
    up_axis: str = "Y",
    front=None,
    mask: np.ndarray | None = None,
    name: str = "mesh",
) -> CanonicalFrame:
    """Frame of a mesh.

    Parameters
    ----------
    points : (n, 3) float
        Local-space points.
    local_to_world : (4, 4) float, optional
        USD row-vector local-to-world matrix (identity by default).
    up_axis : "Y" or "Z"
        The stage's up axis.
    front : str or (3,) float, optional
        World direction the face looks towards. Default +Z for a Y-up stage, -Y for Z-up
        (Blender's front view).
    mask : (n,) bool, optional
        Points that count for the bounding box (default: all).
    """
    p = np.asarray(points, dtype=np.float64)
    m = np.eye(4) if local_to_world is None else np.asarray(local_to_world, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise MeshError("local-to-world transform is not a finite 4x4 matrix", prim=name)
    lin = m[:3, :3]
    det = np.linalg.det(lin)
    if abs(det) < 1e-20:
        raise MeshError("local-to-world transform is singular (zero scale)", prim=name)
    up_axis = str(up_axis).upper()
    if up_axis not in ("Y", "Z"):
        raise UsageError(f"upAxis {up_axis!r} is not Y or Z", prim=name)
    up = parse_direction("+" + up_axis)
    if front is None:
        front = "+Z" if up_axis == "Y" else "-Y"
    rot = rotation_to_canonical(up, parse_direction(front))
    world = p @ lin + m[3, :3]
    rotated = world @ rot
    sel = rotated if mask is None else rotated[np.asarray(mask, dtype=bool)]
    lo, hi = sel.min(0), sel.max(0)
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    if not extent > 0:
        raise MeshError("mesh has no extent in the front view", prim=name)
    s = 2.0 / extent
    centre = (lo + hi) / 2.0
    # canonical = ((p @ lin + t) @ rot - centre) * s
    full = np.eye(4)
    full[:3, :3] = lin @ rot * s
    full[3, :3] = (m[3, :3] @ rot - centre) * s
    return CanonicalFrame(matrix=full, scale=s * abs(det) ** (1.0 / 3.0))


def frontal_turn(points: np.ndarray, landmarks: np.ndarray) -> tuple[float, np.ndarray] | None:
    """The turn about the canonical up axis (+Y) that squares a face up with the camera.

    points : (n, 3) canonical points; landmarks : (68,) int vertex ids (-1 = none). The eye
    line (centroid of the subject's right-eye points 36-41 to the left-eye ones 42-47) is
    turned onto +X, so a face modelled or exported turned about its up axis looks along +Z
    (the stage's up axis is kept: no roll or pitch is taken from the landmarks).

    Returns (angle in degrees, (3, 3) row-vector rotation ``p @ R``), or None when either eye
    has fewer than 3 points or the eye line does not run towards +X (a face seen from behind
    is the landmark stage's to refuse, not this to turn).
    """
    ids = np.asarray(landmarks, dtype=np.int64).ravel()
    if ids.shape != (68,):
        return None
    p = np.asarray(points, dtype=np.float64)
    right, left = ids[36:42], ids[42:48]
    right, left = right[right >= 0], left[left >= 0]
    if len(right) < 3 or len(left) < 3:
        return None
    e = p[left].mean(axis=0) - p[right].mean(axis=0)
    if not e[0] > 0:
        return None
    a = float(np.arctan2(e[2], e[0]))
    c, s = np.cos(a), np.sin(a)
    return float(np.degrees(a)), np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def turned(frame: CanonicalFrame, rotation: np.ndarray) -> CanonicalFrame:
    """``frame`` followed by the row-vector rotation (3, 3) about the canonical origin."""
    r = np.asarray(rotation, dtype=np.float64)
    m = frame.matrix.copy()
    m[:3, :3] = m[:3, :3] @ r
    m[3, :3] = m[3, :3] @ r
    return CanonicalFrame(matrix=m, scale=frame.scale)
