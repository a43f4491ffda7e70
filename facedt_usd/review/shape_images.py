"""Write the per-shape review PNGs of a run (OpenImageIO), one per target and shape.

Layout of one image (``review/shapes/<target>/<NNN>_<shape>.png``): a title row, then one row
per view (front, three-quarter) of four tiles: source neutral, source shape, target neutral,
target shape; a colour bar in mm on the right, common to the four tiles (scale = the larger of
the two faces' largest displacement, rounded up to 1, 2, 2.5 or 5 x 10^k mm).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from facedt_usd.review.png import write_png
from facedt_usd.review.shapes import (VIEWS, ShapeFace, compose_shape_image, nice_scale,
                                      prepare_views, shape_tiles)

__all__ = ["shape_face", "write_shape_images", "safe_name"]

log = logging.getLogger(__name__)


def safe_name(name: str) -> str:
    """File-system-safe stem: letters, digits, ``-``, ``_``, ``.``; others become ``_``."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", str(name)).strip("._")
    return s or "face"


def shape_face(prepared, local_offsets, mm_per_unit: float) -> ShapeFace:
    """ShapeFace of a PreparedFace with ``local_offsets`` (s, n, 3) in its local point space.

    mm_per_unit : millimetres per world unit (1000 * metersPerUnit).
    """
    off = np.asarray(local_offsets, dtype=np.float64).reshape(-1, prepared.mesh.n_points, 3)
    lin = prepared.frame.matrix[:3, :3]
    to_world = np.asarray(prepared.input.local_to_world, dtype=np.float64)[:3, :3]
    mag = np.linalg.norm(off @ to_world, axis=2) * float(mm_per_unit)
    lm = prepared.landmarks
    ids = np.asarray(lm.vertex_ids)
    ok = np.asarray(lm.used, bool) & (ids >= 0)
    return ShapeFace(
        name=prepared.input.prim_path, points=prepared.mesh.points,
        triangles=prepared.mesh.triangles, components=prepared.mesh.components,
        offsets=off @ lin, magnitude_mm=mag, landmark_points=prepared.mesh.points[ids[ok]])


def write_shape_images(folder, source, targets, mm_per_unit: float, resolution: int = 160,
                       cell_px: float = 1.0) -> dict:
    """Write every shape image of a run.

    folder : Path  the review folder (images go to ``folder/shapes/<target>/``)
    source : PreparedFace  the source, whose ``input.blend_shapes`` are the shapes
    targets : list of (PreparedFace, TargetResult)
    Returns {target prim: {shape name: {"image": path relative to folder, "scale_mm": float,
    "source_max_mm": float, "target_max_mm": float}}}.
    """
    folder = Path(folder)
    shapes = list(source.input.blend_shapes)
    if not shapes or not targets:
        return {}
    src_off = np.stack([bs.offsets for bs in shapes])
    src = shape_face(source, src_off, mm_per_unit)
    src_views = prepare_views(src, resolution, cell_px)
    src_cache: dict = {}
    out = {}
    view_names = [v for v, _ in VIEWS]
    for prepared, result in targets:
        names = [s.name for s in result.shapes]
        tgt = shape_face(prepared, np.stack([s.offsets for s in result.shapes]), mm_per_unit)
        tgt_views = prepare_views(tgt, resolution, cell_px)
        sub = folder / "shapes" / safe_name(prepared.review_name)
        entries = {}
        for k, name in enumerate(names):
            s_max = float(src.magnitude_mm[k].max()) if src.magnitude_mm[k].size else 0.0
            t_max = float(tgt.magnitude_mm[k].max()) if tgt.magnitude_mm[k].size else 0.0
            scale = nice_scale(max(s_max, t_max))
            key = (k, scale)
            if key not in src_cache:
                src_cache[key] = shape_tiles(src, src_views, k, scale)
            t_tiles = shape_tiles(tgt, tgt_views, k, scale)
            rows = [(view_names[v], [src_views.neutral[v], src_cache[key][v],
                                     tgt_views.neutral[v], t_tiles[v]])
                    for v in range(len(VIEWS))]
            img = compose_shape_image(
                f"{name}   source {s_max:.2f} mm   target {t_max:.2f} mm",
                ["source neutral", "source shape", "target neutral", "target shape"], rows,
                scale)
            rel = Path("shapes") / sub.name / f"{k:03d}_{safe_name(name)}.png"
            write_png(folder / rel, img)
            entries[name] = {"image": rel.as_posix(), "scale_mm": scale,
                             "source_max_mm": s_max, "target_max_mm": t_max}
        out[prepared.input.prim_path] = entries
    return out
