"""Folded skin: a self-check that a transferred shape does not turn the skin inside out.

A shape that turns many more of the target's skin triangles over (their normal against the
rest normal) than the source's own shape turns over of the source's is folded: the lid or lip
rows asked for a motion the target's surface cannot make smoothly (a stylized eye twice as tall
as the source's, with a thin rim and no lid to roll down), or the correspondence is wrong
there. Nothing here changes the result; the check makes it visible (a warning per shape, an
error with ``--strict``) instead of a wrong shape authored silently.

Per shape, on each face, the *moving* triangles are those with a vertex moved more than
``moving`` × the shape's largest motion; the *folded fraction* is the turned-over share of them.
A target shape warns when at least ``min_triangles`` of its triangles turn over and its
fraction exceeds ``ratio`` × the source's + ``slack`` (``TransferConfig.check_fold_*``).
"""

from __future__ import annotations

import numpy as np

from facedt_usd.geometry import triangle_normals

__all__ = ["folded", "fold_checks"]


def folded(points: np.ndarray, triangles: np.ndarray, offsets: np.ndarray,
           moving: float = 0.01):
    """(turned over (c,) int, moving (c,) int) triangles for offsets (c, n, 3) on a mesh
    (points (n, 3), triangles (t, 3)), one shape at a time."""
    tris = np.asarray(triangles, dtype=np.int64)
    n0 = triangle_normals(points, tris)
    ok = np.linalg.norm(n0, axis=1) > 0.5  # degenerate triangles at rest say nothing
    flips = np.zeros(len(offsets), dtype=np.int64)
    moved = np.zeros(len(offsets), dtype=np.int64)
    for k, off in enumerate(offsets):
        d = np.linalg.norm(off, axis=1)
        top = float(d.max()) if d.size else 0.0
        if not top > 0:
            continue
        mv = ok & (d[tris] > moving * top).any(axis=1)
        if not mv.any():
            continue
        n1 = triangle_normals(points + off, tris[mv])
        flips[k] = int(((n0[mv] * n1).sum(axis=1) < 0).sum())
        moved[k] = int(mv.sum())
    return flips, moved


def fold_checks(source, target, source_offsets, target_offsets, moving: float = 0.01,
                ratio: float = 2.0, slack: float = 0.01, min_triangles: int = 10) -> list:
    """Per shape ``{"target": int, "source": int, "target_fraction": float,
    "source_fraction": float, "warning": str | None}``.

    source, target : the skins (FaceMesh, canonical); source_offsets (c, ns, 3),
    target_offsets (c, nt, 3) their offsets.
    """
    fs, ms = folded(source.points, source.triangles, source_offsets, moving)
    ft, mt = folded(target.points, target.triangles, target_offsets, moving)
    out = []
    for k in range(len(target_offsets)):
        s_frac = fs[k] / ms[k] if ms[k] else 0.0
        t_frac = ft[k] / mt[k] if mt[k] else 0.0
        warn = None
        if ft[k] >= min_triangles and t_frac > ratio * s_frac + slack:
            warn = (f"the skin folds: {int(ft[k])} of the {int(mt[k])} triangles it moves turn "
                    f"over ({100 * t_frac:.1f} %; the source's shape turns {100 * s_frac:.1f} % "
                    "of its own): look at the shape before use; if the lids or lips fold, try "
                    "without their rows (transfer.contact_regions, transfer.seal_pairs)")
        out.append({"target": int(ft[k]), "source": int(fs[k]),
                    "target_fraction": round(float(t_frac), 4),
                    "source_fraction": round(float(s_frac), 4), "warning": warn})
    return out
