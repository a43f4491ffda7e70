"""Rules on one mesh's arrays (a :class:`~facedt_usd.job.FaceInput` read from one Mesh prim).

Pure numpy. They run on every mesh of the job (each part of a face made of several prims on its
own, so a problem names the part's prim) before the parts are merged and before any solve.
"""

from __future__ import annotations

import numpy as np

from facedt_usd.checks import Rule, RuleSet
from facedt_usd.errors import MeshError
from facedt_usd.job import FaceInput
from facedt_usd.landmarks.ids import LandmarkIds
from facedt_usd.landmarks.seeds import Seeds, seeds_from_array
from facedt_usd.mesh import (
    inconsistent_edges,
    seam_pairs,
    shared_edge_count,
    triangulate,
    zero_area,
)

__all__ = ["MESH_RULES", "PointsRule", "FinitePointsRule", "TopologyRule", "TransformRule",
           "DegenerateTrianglesRule", "WindingRule", "UnweldedSeamRule", "LandmarkPrimvarRule",
           "SeedPrimvarRule",
           "mesh_triangles", "SEAM_TOLERANCE"]


def _list(ids, limit: int = 8) -> str:
    ids = [int(i) for i in ids]
    more = f" and {len(ids) - limit} more" if len(ids) > limit else ""
    return ", ".join(map(str, ids[:limit])) + more


def mesh_triangles(face: FaceInput):
    """((t, 3) int64 fan triangles, (t,) int64 polygon of each) of a mesh whose topology is
    valid, else (None, None)."""
    try:
        return triangulate(face.face_vertex_counts, face.face_vertex_indices,
                           len(face.points), name=face.prim_path)
    except MeshError:
        return None, None


class PointsRule(Rule):
    name = "mesh-points"
    description = "the mesh has at least 3 points at the default time"
    error = MeshError

    def check(self, face: FaceInput):
        n = len(face.points)
        if n < 3:
            yield self.fail(face.prim_path, f"the mesh has {n} points (points = [] or unset at "
                            "the default time): author its points, or leave this prim out of "
                            "the job (--source/--target or the FaceDTJob prim)")


class FinitePointsRule(Rule):
    name = "mesh-finite-points"
    description = "every point is finite (no NaN or infinite coordinate)"
    error = MeshError

    def check(self, face: FaceInput):
        pts = np.asarray(face.points, np.float64).reshape(-1, 3)
        bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
        if bad.size:
            yield self.fail(face.prim_path, f"{bad.size} point(s) hold NaN or infinite "
                            f"coordinates (point {_list(bad)}): fix them in the DCC and "
                            "re-export the mesh")


class TopologyRule(Rule):
    name = "mesh-topology"
    description = ("faceVertexCounts and faceVertexIndices agree, every index names a point, "
                   "at least one polygon has 3 or more vertices")
    error = MeshError

    def check(self, face: FaceInput):
        if len(face.points) < 3:
            return  # PointsRule said it
        try:
            triangulate(face.face_vertex_counts, face.face_vertex_indices, len(face.points),
                        name=face.prim_path)
        except MeshError as exc:
            yield self.fail(face.prim_path, exc.detail)


class TransformRule(Rule):
    name = "mesh-transform"
    description = "the mesh's local-to-world transform is finite and not of zero scale"
    error = MeshError

    def check(self, face: FaceInput):
        m = np.asarray(face.local_to_world, np.float64)
        if face.placed_by == "geomBindTransform":
            fix = ("fix the mesh's primvars:skel:geomBindTransform (or the one it inherits) or "
                   "the transform of the Skeleton it is bound to (UsdSkel draws a skinned mesh "
                   "through them, not through its own xformOps)")
        else:
            fix = "fix the xformOps of the mesh or its ancestors"
        if m.shape != (4, 4) or not np.isfinite(m).all():
            yield self.fail(face.prim_path, "the local-to-world transform is not a finite 4x4 "
                            f"matrix: {fix}")
        elif abs(np.linalg.det(m[:3, :3])) < 1e-20:
            yield self.fail(face.prim_path, "the local-to-world transform has zero scale on "
                            f"some axis: {fix.replace('xformOps', 'xformOp:scale', 1)}")


def _clean(face: FaceInput):
    """(points (n, 3), triangles (t, 3), polygon of each triangle) of a mesh the earlier
    rules accept, else None."""
    tris, poly = mesh_triangles(face)
    pts = np.asarray(face.points, np.float64).reshape(-1, 3)
    if tris is None or len(pts) < 3 or not np.isfinite(pts).all():
        return None
    return pts, tris, poly


class _GeometryRule(Rule):
    """A mesh rule that looks at the triangulated geometry: it runs only on meshes the earlier
    rules accept (:func:`_clean`) and implements :meth:`check_geometry`."""

    def check(self, face: FaceInput):
        clean = _clean(face)
        if clean is not None:
            yield from self.check_geometry(face, *clean)

    def check_geometry(self, face: FaceInput, pts, tris, poly):
        """pts : (n, 3) float64; tris : (t, 3) int64; poly : (t,) polygon of each triangle."""
        raise NotImplementedError


class DegenerateTrianglesRule(_GeometryRule):
    name = "mesh-degenerate-triangles"
    description = ("triangles of zero area are named and left out of the solve; a mesh of only "
                   "such triangles is refused")
    error = MeshError

    def check_geometry(self, face: FaceInput, pts, tris, poly):
        zero = zero_area(pts, tris)
        if zero.all():
            yield self.fail(face.prim_path, "every triangle of the mesh has zero area: the "
                            "points are collapsed; re-export the mesh")
        elif zero.any():
            faces = np.unique(poly[zero])
            yield self.warn(face.prim_path, f"{int(zero.sum())} zero-area triangle(s) of "
                            f"{len(tris)}, in polygon(s) {_list(faces)} (faceVertexCounts "
                            "order); they are left out of the solve (collapsed edges welded) "
                            "and their vertices follow their neighbours: merge or delete them "
                            "in the DCC to silence this")


WINDING_LIMIT = 0.02
"""Share of shared edges joining oppositely wound triangles above which a mesh is refused."""

SEAM_TOLERANCE = 1e-6
"""Coincident means closer than this times the mesh's bounding-box diagonal."""


class WindingRule(_GeometryRule):
    name = "mesh-winding"
    description = "neighbouring polygons are wound the same way (normals consistent)"
    error = MeshError

    def check_geometry(self, face: FaceInput, pts, tris, poly):
        bad = inconsistent_edges(tris)
        shared = shared_edge_count(tris)
        if not len(bad) or not shared:
            return
        t = np.asarray(tris)
        e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
        first = np.flatnonzero((e[:, 0] == bad[0, 0]) & (e[:, 1] == bad[0, 1])) % len(t)
        where = f"e.g. polygons {_list(np.unique(poly[first]))} along edge {bad[0, 0]}-{bad[0, 1]}"
        text = (f"{len(bad)} of {shared} shared edges join polygons wound opposite ways "
                f"({where})")
        if len(bad) > WINDING_LIMIT * shared:
            yield self.fail(face.prim_path, text + ": the normals flip from polygon to polygon, "
                            "so the face renders inside-out in patches and its landmarks "
                            "cannot be found; unify the normals (Blender: Mesh > Normals > "
                            "Recalculate Outside; Maya: Mesh Display > Conform) and re-export")
        else:
            yield self.warn(face.prim_path, text + " (or non-manifold edges): unify the normals "
                            "in the DCC if the transfer looks wrong there")


class UnweldedSeamRule(_GeometryRule):
    name = "mesh-unwelded-seam"
    description = ("coincident unwelded vertices along open seams are reported; a target is "
                   "welded for the solve and every copy gets the result")
    error = MeshError

    def check_geometry(self, face: FaceInput, pts, tris, poly):
        tol = SEAM_TOLERANCE * float(np.linalg.norm(np.ptp(pts, axis=0)))
        offsets = [b.offsets for b in face.blend_shapes]
        pairs = seam_pairs(pts, tris, tol, np.asarray(offsets) if offsets else None)
        if not len(pairs):
            return
        show = ", ".join(f"{a}/{b}" for a, b in pairs[:4].tolist())
        text = (f"{len(pairs)} pairs of coincident vertices are not welded (vertices {show}"
                f"{' ...' if len(pairs) > 4 else ''})")
        if face.blend_shapes or face.time_samples is not None:
            # a source: its shapes move both copies alike (pairs they separate are left out),
            # the transfer reads its triangles as they are
            yield self.note(face.prim_path, text + "; the source is read as it is")
        else:
            yield self.warn(face.prim_path, text + ": the mesh is split along a seam; it is "
                            "welded for the solve and every copy gets the result; weld the "
                            "seam in the DCC (merge by distance) to silence this")


class LandmarkPrimvarRule(Rule):
    name = "landmark-primvar"
    description = "primvars:facedt:landmarks, when authored, holds 68 vertex ids of this mesh"
    error = MeshError  # LandmarkIds.parse raises LandmarkIdsError (exit 4)

    def check(self, face: FaceInput):
        if face.landmarks is not None and len(face.points) >= 3:
            LandmarkIds.parse(face.landmarks, len(face.points), face.prim_path,
                              "primvars:facedt:landmarks")
        return ()


class SeedPrimvarRule(Rule):
    name = "seed-primvar"
    description = ("primvars:facedt:seeds, when authored, holds 5 vertex ids of this mesh "
                   "(eye_right, eye_left, nose_tip, mouth_right, mouth_left; -1 not given), "
                   "at least two given")
    error = MeshError  # Seeds.parse raises LandmarkIdsError (exit 4)

    def check(self, face: FaceInput):
        if face.seeds is not None and len(face.points) >= 3:
            origin = "primvars:facedt:seeds"
            Seeds.parse(seeds_from_array(face.seeds, face.prim_path, origin),
                        face.points, face.prim_path, origin)
        return ()


MESH_RULES = RuleSet([PointsRule(), FinitePointsRule(), TopologyRule(), TransformRule(),
                      DegenerateTrianglesRule(), WindingRule(), UnweldedSeamRule(),
                      LandmarkPrimvarRule(), SeedPrimvarRule()])
"""The mesh rules in run order."""
