"""Generate the demo shot in ``examples/demo/`` from the shared ICT-FaceKit data.

    python examples/make_example.py            # writes examples/demo/*.usd*

The shot is deliberately awkward, as real shots are:

* ``source_head.usdc``: ICT identity A (head, eyeballs, teeth, mouth interior), Y-up, centimetres
  (``metersPerUnit = 0.01``), 26 ARKit-style expressions as sparse UsdSkel BlendShapes driven by a
  48-frame SkelAnimation.
* ``target_head.usdc``: ICT identity B, re-meshed by quadric decimation to another topology
  (about 10k vertices), in metres, Z-up (front = -Y, Blender's convention), no blend shapes.
* ``shot.usda``: Z-up, metres; references both assets (the source through a corrective
  rotate/scale, as a pipeline does when it brings a Y-up centimetre asset into a Z-up metre
  shot) and holds a ``FaceDTJob`` prim naming the source and the target.

Needs the development extra (``pip install -e '.[dev]'``: fast-simplification for the
decimation). The ICT-FaceKit data is MIT-licensed (USC Institute for Creative
Technologies); see NOTICE.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import ictdata  # noqa: E402

SHAPES = (
    "eyeBlink_L", "eyeBlink_R", "eyeLookUp_L", "eyeLookUp_R", "eyeLookDown_L", "eyeLookDown_R",
    "eyeLookIn_L", "eyeLookIn_R", "eyeLookOut_L", "eyeLookOut_R", "jawOpen", "mouthClose",
    "mouthSmile_L", "mouthSmile_R", "mouthFunnel", "mouthPucker", "browInnerUp_L",
    "browInnerUp_R", "browDown_L", "browDown_R", "cheekPuff_L", "cheekPuff_R", "noseSneer_L",
    "noseSneer_R", "mouthFrown_L", "mouthFrown_R",
)
SOURCE_SEED, TARGET_SEED = 1, 2
TARGET_VERTICES = 10_000
FRAMES = 48


def build_source(ict):
    keep = ictdata.vertex_mask(ict, ictdata.HEAD_PIECES)
    ids, counts, indices = ictdata.polygons_subset(ict, keep)
    head = ictdata.random_identity(ict, SOURCE_SEED)[ids]
    names = [str(n) for n in ict["expression_names"]]
    deltas = {s: ict["expression_modes"][names.index(s)][ids] for s in SHAPES}
    return head, counts, indices, deltas


def build_target(ict):
    keep = ictdata.vertex_mask(ict, ictdata.HEAD_PIECES)
    ids, counts, indices = ictdata.polygons_subset(ict, keep)
    head = ictdata.random_identity(ict, TARGET_SEED)[ids]
    tris = ictdata.triangulate(counts, indices)
    cm, new_tris = ictdata.decimate(head, tris, TARGET_VERTICES)
    # Y-up centimetres -> Z-up metres (x, y, z) -> (x, -z, y); the face now looks along -Y
    m = np.stack([cm[:, 0], -cm[:, 2], cm[:, 1]], axis=1) * 0.01
    return m, new_tris


def _mesh(stage, path: str, points: np.ndarray, counts: np.ndarray, indices: np.ndarray):
    """A polygonal (subdivision none) Mesh prim with its extent."""
    from pxr import Gf, UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = points.min(0), points.max(0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    return mesh


def _new_stage(path: Path, up_axis, meters_per_unit: float, animated: bool):
    """A new stage with its up axis and units, and the shot's frame range when animated."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    if animated:
        stage.SetStartTimeCode(1)
        stage.SetEndTimeCode(FRAMES)
        stage.SetTimeCodesPerSecond(24)
    return stage


def write(outdir: Path) -> None:
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    import facedt_usd.usd  # noqa: F401  (registers the FaceDTJob schema)

    ict = ictdata.load_ict()
    outdir.mkdir(parents=True, exist_ok=True)

    # ---- source asset ---------------------------------------------------------------------
    head, counts, indices, deltas = build_source(ict)
    path = outdir / "source_head.usdc"
    stage = _new_stage(path, UsdGeom.Tokens.y, 0.01, animated=True)
    root = UsdSkel.Root.Define(stage, "/Head")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = _mesh(stage, "/Head/Face", head, counts, indices)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    targets = []
    for name in SHAPES:
        d = deltas[name]
        moving = np.flatnonzero(np.linalg.norm(d, axis=1) > 1e-5)
        bs = UsdSkel.BlendShape.Define(stage, f"/Head/Face/{name}")
        bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(d[moving].astype(np.float32)))
        bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(moving.astype(np.int32)))
        targets.append(bs.GetPath())
    binding.CreateBlendShapesAttr(Vt.TokenArray(list(SHAPES)))
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    skel = UsdSkel.Skeleton.Define(stage, "/Head/Skel")
    skel.CreateJointsAttr(Vt.TokenArray([]))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([]))
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    anim = UsdSkel.Animation.Define(stage, "/Head/Skel/Anim")
    anim.CreateBlendShapesAttr(Vt.TokenArray(list(SHAPES)))
    w_attr = anim.CreateBlendShapeWeightsAttr()
    centres = np.linspace(2, FRAMES - 1, len(SHAPES))
    for f in range(1, FRAMES + 1):
        w = np.clip(1.0 - np.abs(f - centres) / 3.0, 0.0, 1.0)
        w_attr.Set(Vt.FloatArray.FromNumpy(w.astype(np.float32)), Usd.TimeCode(f))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [anim.GetPath()])
    stage.GetRootLayer().Save()

    # ---- target asset ---------------------------------------------------------------------
    pts, tris = build_target(ict)
    path = outdir / "target_head.usdc"
    stage = _new_stage(path, UsdGeom.Tokens.z, 1.0, animated=False)
    char = UsdGeom.Xform.Define(stage, "/Character")
    stage.SetDefaultPrim(char.GetPrim())
    _mesh(stage, "/Character/Head", pts, np.full(len(tris), 3), tris.ravel())
    stage.GetRootLayer().Save()

    # ---- shot -----------------------------------------------------------------------------
    path = outdir / "shot.usda"
    stage = _new_stage(path, UsdGeom.Tokens.z, 1.0, animated=True)
    shot = UsdGeom.Xform.Define(stage, "/Shot")
    stage.SetDefaultPrim(shot.GetPrim())
    # typeless def: the SkelRoot type comes through the reference
    src = UsdGeom.Xformable(stage.DefinePrim("/Shot/Source"))
    src.GetPrim().GetReferences().AddReference("./source_head.usdc")
    src.AddTranslateOp().Set(Gf.Vec3d(-0.2, 0.0, 0.0))
    src.AddRotateXOp().Set(90.0)
    src.AddScaleOp().Set(Gf.Vec3f(0.01, 0.01, 0.01))
    tgt = UsdGeom.Xformable(stage.DefinePrim("/Shot/Target"))
    tgt.GetPrim().GetReferences().AddReference("./target_head.usdc")
    tgt.AddTranslateOp().Set(Gf.Vec3d(0.2, 0.0, 0.0))
    job = stage.DefinePrim("/Shot/FaceDTJob", "FaceDTJob")
    job.CreateRelationship("facedt:source").SetTargets([Sdf.Path("/Shot/Source/Face")])
    job.CreateRelationship("facedt:targets").SetTargets([Sdf.Path("/Shot/Target/Head")])
    job.CreateAttribute("facedt:front", Sdf.ValueTypeNames.Token, variability=Sdf.VariabilityUniform
                        ).Set("")
    job.CreateAttribute("facedt:options", Sdf.ValueTypeNames.String,
                        variability=Sdf.VariabilityUniform).Set("{}")
    job.CreateAttribute("facedt:schemaVersion", Sdf.ValueTypeNames.Int,
                        variability=Sdf.VariabilityUniform).Set(1)
    stage.GetRootLayer().Save()


if __name__ == "__main__":
    write(HERE / "demo")
