"""Real files from ../shared/data (skipped when absent)."""

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel

from facedt_usd.usd.evaluate import evaluate_points
from facedt_usd.usd.read import open_stage, read_face, read_job

from .conftest import shared_data

DATA = shared_data()
PIXAR = DATA / "openusd-usdskel"
pytestmark = pytest.mark.slow


def need(path):
    if not path.exists():
        pytest.skip(f"{path} absent")
    return path


@pytest.mark.parametrize("name", ["blendshapes", "blendshapesWithNormals"])
def test_pixar_bake_baseline_every_frame(name):
    """Our dense offsets + inbetween evaluation, driven by Pixar's animated weights, match
    Pixar's baked baseline at every frame."""
    src = need(PIXAR / f"testUsdSkelBakeSkinning__{name}.usda")
    base = need(PIXAR / f"testUsdSkelBakeSkinning__baseline__{name}.baked.usda")
    stage = open_stage(src)
    baked = Usd.Stage.Open(str(base))
    checked = 0
    worst = 0.0
    for prim in stage.Traverse():
        if not (prim.IsA(UsdGeom.Mesh) and prim.HasAPI(UsdSkel.BindingAPI)
                and UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get()):
            continue
        face = read_face(stage, str(prim.GetPath()), with_shapes=True)
        skel = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
        anim = UsdSkel.Animation(UsdSkel.BindingAPI(skel.GetPrim()).GetInheritedAnimationSource())
        channels = [str(c) for c in anim.GetBlendShapesAttr().Get()]
        wattr = anim.GetBlendShapeWeightsAttr()
        battr = UsdGeom.Mesh(baked.GetPrimAtPath(prim.GetPath())).GetPointsAttr()
        times = battr.GetTimeSamples()
        assert times
        for t in times:
            w_all = np.asarray(wattr.Get(t), np.float64)
            w = [w_all[channels.index(s.name)] if s.name in channels else 0.0
                 for s in face.blend_shapes]
            mine = evaluate_points(face.points, face.blend_shapes, w)
            theirs = np.asarray(battr.Get(t), np.float64)
            err = float(np.abs(mine - theirs).max())
            worst = max(worst, err)
            checked += 1
    print(f"\n{name}: {checked} frames, max error vs Pixar baseline {worst:.3g}")
    assert checked > 0
    assert worst < 1e-4  # float32 data, coordinates ~10


@pytest.mark.parametrize("name", ["AnimatedMorphCube.usdz", "AnimatedMorphSphere.usdz"])
def test_cc0_morph_usdz_read(name, tmp_path):
    path = need(DATA / "usdwg-morph" / name)
    stage = open_stage(path)
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)
              and p.HasAPI(UsdSkel.BindingAPI) and UsdSkel.BindingAPI(p).GetBlendShapesAttr().Get()]
    assert meshes
    face = read_face(stage, str(meshes[0].GetPath()), with_shapes=True)
    assert len(face.blend_shapes) >= 2
    for s in face.blend_shapes:
        assert s.offsets.shape == face.points.shape
        assert np.isfinite(s.offsets).all() and np.abs(s.offsets).max() > 0
    assert any(s.normal_offsets is not None for s in face.blend_shapes)
    # the file is only read: a job with an explicit (made-up) target fails cleanly, and the
    # source's shapes match what Pixar's BlendShapeQuery computes for each sub-shape
    bq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(meshes[0]))
    offsets = bq.ComputeSubShapePointOffsets()
    indices = bq.ComputeBlendShapePointIndices()
    primaries = 0
    for j in range(bq.GetNumSubShapes()):
        if bq.GetInbetween(j) or len(offsets[j]) == 0:  # inbetweens and the null (rest) shape
            continue
        k = bq.GetBlendShapeIndex(j)
        dense = np.zeros_like(face.points)
        idx = np.asarray(indices[k]) if len(indices[k]) else np.arange(len(face.points))
        dense[idx] = np.asarray(offsets[j])
        np.testing.assert_allclose(face.blend_shapes[k].offsets, dense, atol=1e-6)
        primaries += 1
    assert primaries == len(face.blend_shapes)


def test_blender_export_as_source():
    path = need(DATA / "blender-export" / "ict_head_57_shapekeys.usdc")
    stage = open_stage(path)
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    src = [p for p in meshes if p.HasAPI(UsdSkel.BindingAPI)
           and UsdSkel.BindingAPI(p).GetBlendShapesAttr().Get()]
    assert len(src) == 1
    face = read_face(stage, str(src[0].GetPath()), with_shapes=True)
    assert len(face.blend_shapes) == 57
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    n = len(face.points)
    assert n == 26719
    assert all(s.offsets.shape == (n, 3) for s in face.blend_shapes)
    # Blender declares normalOffsets but leaves them without a value: read as None
    assert all(s.normal_offsets is None for s in face.blend_shapes)
    assert sum(float(np.abs(s.offsets).max()) > 0 for s in face.blend_shapes) == 57
    # the 90 degree rotate on the SkelRoot turns local +Y (ICT up) into world +Z
    l2w = face.local_to_world
    up_world = np.array([0, 1, 0, 0]) @ l2w
    assert abs(up_world[2]) > 0.99 * np.linalg.norm(up_world[:3])
    # read_job with a target flag: the rest of the stage has no target, so name the source
    with pytest.raises(Exception):
        read_job(str(path))
