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
from facedt_usd.mesh import triangle_normals, triangulate

__all__ = ["MESH_RULES", "PointsRule", "FinitePointsRule", "TopologyRule", "TransformRule",
           "DegenerateTrianglesRule", "LandmarkPrimvarRule", "mesh_triangles"]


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
        if m.shape != (4, 4) or not np.isfinite(m).all():
            yield self.fail(face.prim_path, "the local-to-world transform is not a finite 4x4 "
                            "matrix: fix the xformOps of the mesh or its ancestors")
        elif abs(np.linalg.det(m[:3, :3])) < 1e-20:
            yield self.fail(face.prim_path, "the local-to-world transform has zero scale on "
                            "some axis: fix the xformOp:scale of the mesh or its ancestors")


class DegenerateTrianglesRule(Rule):
    name = "mesh-degenerate-triangles"
    description = "triangles of zero area are named (they carry no deformation); all zero refused"
    error = MeshError

    def check(self, face: FaceInput):
        tris, poly = mesh_triangles(face)
        pts = np.asarray(face.points, np.float64).reshape(-1, 3)
        if tris is None or len(pts) < 3 or not np.isfinite(pts).all():
            return
        area2 = np.linalg.norm(triangle_normals(pts, tris, normalize=False), axis=1)
        zero = area2 <= 1e-12 * max(float(np.ptp(pts, axis=0).max()), 1e-300) ** 2
        if zero.all():
            yield self.fail(face.prim_path, "every triangle of the mesh has zero area: the "
                            "points are collapsed; re-export the mesh")
        elif zero.any():
            faces = np.unique(poly[zero])
            yield self.warn(face.prim_path, f"{int(zero.sum())} zero-area triangle(s) of "
                            f"{len(tris)}, in polygon(s) {_list(faces)} (faceVertexCounts "
                            "order); they are kept but carry no deformation: merge or delete "
                            "them in the DCC if the transfer looks wrong there")


class LandmarkPrimvarRule(Rule):
    name = "landmark-primvar"
    description = "primvars:facedt:landmarks, when authored, holds 68 vertex ids of this mesh"
    error = MeshError  # LandmarkIds.parse raises LandmarkIdsError (exit 4)

    def check(self, face: FaceInput):
        if face.landmarks is not None and len(face.points) >= 3:
            LandmarkIds.parse(face.landmarks, len(face.points), face.prim_path,
                              "primvars:facedt:landmarks")
        return ()


MESH_RULES = RuleSet([PointsRule(), FinitePointsRule(), TopologyRule(), TransformRule(),
                      DegenerateTrianglesRule(), LandmarkPrimvarRule()])
"""The mesh rules in run order."""
