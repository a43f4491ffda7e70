"""Targets whose points move on their own: one its rig skins to joints (a game or film
character's head, bound to a neck and a head joint whose animation turns it), one whose points
are a cache (an export that wrote its animation as points). The output is verified (the blend
shapes checked alone, the rig's skinning and the cache left to them), and in UsdSkel the
transferred shapes ride the joints (applied before the skinning, as UsdSkel defines) and add to
the cache's points."""

from __future__ import annotations

import numpy as np
import pytest

from facedt_usd import api
from tests.test_pipeline import make_shot, read_offsets

pytest.importorskip("pxr")

from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

TURN = 30.0  # degrees the head joint turns about +Y at frame 2


#: (row vectors) a bind transform that holds units and an up axis: points written ten times
#: larger and turned to Z-up, taken back by the mesh's geomBindTransform
BIND = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, -0.1], [0.0, 0.1, 0.0]])


def _rig_target(shot, rigid=False, bind=None, skel_root=True):
    """Skin /World/Tgt/Face to a root and a head joint: the upper half of the face to the
    head, the lower to the root, the head turned by :data:`TURN` at frame 2 (``rigid``: the
    whole face to the head, by constant influences its parent prim authors for its subtree;
    ``bind`` (3, 3): the face's points written as ``points @ inv(bind)`` and its
    geomBindTransform ``bind``, so that UsdSkel draws the same face; ``skel_root`` False:
    /World/Tgt stays an Xform, so that the shot does not skin the face)."""
    stage = Usd.Stage.Open(str(shot))
    if skel_root:
        stage.GetPrimAtPath("/World/Tgt").SetTypeName("SkelRoot")
    skel = UsdSkel.Skeleton.Define(stage, "/World/Tgt/Rig")
    joints = Vt.TokenArray(["root", "root/head"])
    skel.CreateJointsAttr(joints)
    ident = Gf.Matrix4d(1.0)
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([ident, ident]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([ident, ident]))
    anim = UsdSkel.Animation.Define(stage, "/World/Tgt/Rig/Anim")
    anim.CreateJointsAttr(joints)
    anim.CreateTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0.0)] * 2))
    anim.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1.0)] * 2))
    turned = Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 1, 0), TURN).GetQuat())
    rot = anim.CreateRotationsAttr()
    rot.Set(Vt.QuatfArray([Gf.Quatf(1.0)] * 2), 1.0)
    rot.Set(Vt.QuatfArray([Gf.Quatf(1.0), turned]), 2.0)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [anim.GetPath()])
    face = stage.GetPrimAtPath("/World/Tgt/Face")
    pts = np.asarray(UsdGeom.Mesh(face).GetPointsAttr().Get(), np.float64)
    head = pts[:, 1] > 0.0
    binding = UsdSkel.BindingAPI.Apply(face)
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    if bind is None:
        binding.CreateGeomBindTransformAttr().Set(ident)
    else:
        g = np.eye(4)
        g[:3, :3] = bind
        binding.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(*g.ravel().tolist()))
        UsdGeom.Mesh(face).GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(
            (pts @ np.linalg.inv(bind)).astype(np.float32)))
    if rigid:
        head[:] = True
        parent = UsdSkel.BindingAPI.Apply(stage.GetPrimAtPath("/World/Tgt"))
        parent.CreateJointIndicesPrimvar(True, 1).Set(Vt.IntArray([1]))
        parent.CreateJointWeightsPrimvar(True, 1).Set(Vt.FloatArray([1.0]))
    else:
        binding.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray(head.astype(int).tolist()))
        binding.CreateJointWeightsPrimvar(False, 1).Set(Vt.FloatArray([1.0] * len(pts)))
    stage.GetRootLayer().Save()
    return head


@pytest.mark.parametrize("rigid", [False, True], ids=["per-point", "inherited-rigid"])
def test_a_target_skinned_to_joints_is_verified_and_its_shapes_ride_the_joints(tmp_path, rigid):
    shot = make_shot(tmp_path)
    head = _rig_target(shot, rigid)
    out = tmp_path / "out"
    report = api.process(str(shot), str(out))
    assert report.exit_code == 0
    verify = report.outputs["verify"]["/World/Tgt/Face"]
    assert verify["joint_skinning"] == "left out: the rig's own"
    assert verify["max_error"] < 1e-4 and verify["shapes_checked"] == 3
    wrapper = str(next(out.glob("*.facedt.usda")))
    offsets = read_offsets(wrapper, "/World/Tgt/Face")
    # in UsdSkel, with the rig's skinning: a shape at weight 1 with the head turned moves the
    # head's points by the shape's offsets turned with the head
    stage = Usd.Stage.Open(wrapper)
    stage.SetEditTarget(Usd.EditTarget(stage.GetSessionLayer()))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/World/Tgt/Rig/Anim"))
    names = [str(n) for n in anim.GetBlendShapesAttr().Get()]
    name = max(offsets, key=lambda n: float(np.abs(offsets[n][0][head]).max()))
    w = np.zeros(len(names), np.float32)
    weights = anim.GetBlendShapeWeightsAttr()
    weights.Clear()
    weights.Set(Vt.FloatArray.FromNumpy(w), 2.0)
    w[names.index(name)] = 1.0
    weights.Set(Vt.FloatArray.FromNumpy(w), 3.0)
    assert UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(1.0, 3.0))
    mesh = stage.GetPrimAtPath("/World/Tgt/Face")
    attr, xf = UsdGeom.Mesh(mesh).GetPointsAttr(), UsdGeom.Xformable(mesh)

    def world(t):  # a rigid binding is baked into the prim's transform, the others into points
        m = np.array(xf.ComputeLocalToWorldTransform(t))
        return np.asarray(attr.Get(t), np.float64) @ m[:3, :3] + m[3, :3]

    moved = world(3.0) - world(2.0)
    lin = np.array(xf.ComputeLocalToWorldTransform(1.0))[:3, :3]  # the head not turned
    turn = np.array(Gf.Matrix3d(Gf.Rotation(Gf.Vec3d(0, 1, 0), TURN)))  # row vectors
    off = offsets[name][0]
    assert np.abs(off[head]).max() > 1e-3
    np.testing.assert_allclose(moved[head], off[head] @ turn @ lin, atol=2e-5)
    if (~head).any():
        np.testing.assert_allclose(moved[~head], off[~head] @ lin, atol=2e-5)


def test_a_skinned_target_is_read_at_the_size_and_turn_its_bind_transform_gives(tmp_path):
    """A target whose points are in another space than UsdSkel draws them in (ten times larger
    and Z-up, its geomBindTransform taking them back, the prim at the identity) is the same
    face as the plain rig: the same shapes in the points' own space and the same millimetres
    in the report (read through the prim's transform alone, they were ten times larger)."""
    runs = {}
    for name, bind in (("plain", None), ("bind", BIND)):
        folder = tmp_path / name
        folder.mkdir()
        shot = make_shot(folder)
        _rig_target(shot, bind=bind)
        report = api.process(str(shot), str(folder / "out"))
        assert report.exit_code == 0, (report.error, report.findings)
        wrapper = str(next((folder / "out").glob("*.facedt.usda")))
        runs[name] = (report.targets["/World/Tgt/Face"]["shapes"],
                      read_offsets(wrapper, "/World/Tgt/Face"))
    (plain, plain_off), (bound, bound_off) = runs["plain"], runs["bind"]
    assert set(plain) == set(bound) == set(plain_off)
    for name in plain:
        np.testing.assert_allclose(bound[name]["max_displacement_mm"],
                                   plain[name]["max_displacement_mm"], rtol=1e-3)
        np.testing.assert_allclose(bound_off[name][0] @ BIND, plain_off[name][0], atol=1e-5)


def test_skinning_the_shot_does_not_evaluate_is_named_before_the_output_evaluates_it(tmp_path):
    """A face bound to joints with no SkelRoot above it (a typed ``def Xform`` over an asset's
    SkelRoot) is drawn unskinned by the shot; the SkelRoot the blend shapes need makes UsdSkel
    skin it in the output. The input rules say so (a warning naming the skeleton and the fix),
    and say nothing of a rig the shot already skins."""
    from facedt_usd.usd.read import inspect_job

    for skel_root in (False, True):
        folder = tmp_path / str(skel_root)
        folder.mkdir()
        shot = make_shot(folder)
        _rig_target(shot, skel_root=skel_root)
        job, problems = inspect_job(str(shot), authoring=True)
        assert job is not None
        said = [p for p in problems if p.rule == "target-skel-root"]
        if skel_root:
            assert said == []
        else:
            assert [(p.severity, p.prim) for p in said] == [("warning", "/World/Tgt/Face")]
            assert "/World/Tgt/Rig" in said[0].message and "def SkelRoot" in said[0].message


def test_a_skinned_target_whose_bind_transform_collapses_it_is_refused_naming_it(tmp_path):
    """A geomBindTransform of zero scale draws the skinned face as a point: refused before
    any work (exit 5), the message naming the bind transform, not the prim's xformOps."""
    import hashlib

    from facedt_usd.errors import MeshError

    shot = make_shot(tmp_path)
    _rig_target(shot)
    stage = Usd.Stage.Open(str(shot))
    UsdSkel.BindingAPI(stage.GetPrimAtPath("/World/Tgt/Face")).GetGeomBindTransformAttr().Set(
        Gf.Matrix4d(Gf.Vec4d(1.0, 0.0, 1.0, 1.0)))
    stage.GetRootLayer().Save()
    before = hashlib.sha256(shot.read_bytes()).hexdigest()
    with pytest.raises(MeshError, match="geomBindTransform") as e:
        api.process(str(shot), str(tmp_path / "out"))
    assert e.value.exit_code == 5 and str(e.value).startswith("/World/Tgt/Face:")
    assert hashlib.sha256(shot.read_bytes()).hexdigest() == before


def _bake_pair(wrapper, name, time):
    """(points at ``time`` with every channel at 0, with ``name`` at 1), baked by UsdSkel."""
    stage = Usd.Stage.Open(wrapper)
    stage.SetEditTarget(Usd.EditTarget(stage.GetSessionLayer()))
    mesh = stage.GetPrimAtPath("/World/Tgt/Face")
    anim = UsdSkel.BindingAPI(UsdSkel.BindingAPI(mesh).GetInheritedSkeleton().GetPrim()) \
        .GetInheritedAnimationSource()
    anim = UsdSkel.Animation(anim)
    names = [str(n) for n in anim.GetBlendShapesAttr().Get()]
    weights = anim.GetBlendShapeWeightsAttr()
    weights.Clear()
    w = np.zeros(len(names), np.float32)
    weights.Set(Vt.FloatArray.FromNumpy(w), time)
    w[names.index(name)] = 1.0
    weights.Set(Vt.FloatArray.FromNumpy(w), time + 1.0)
    attr = UsdGeom.Mesh(mesh).GetPointsAttr()
    cache = attr.Get(time)
    if attr.GetNumTimeSamples():  # the cache's points of ``time`` at the next frame as well
        attr.Set(cache, time + 1.0)
    assert UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(time, time + 1.0))
    return (np.asarray(attr.Get(time), np.float64), np.asarray(attr.Get(time + 1.0), np.float64),
            np.asarray(cache, np.float64))


def test_a_target_whose_points_are_a_cache_is_verified_and_its_shapes_add_to_it(tmp_path):
    shot = make_shot(tmp_path)
    stage = Usd.Stage.Open(str(shot))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Tgt/Face")).GetPointsAttr()
    rest = np.asarray(attr.Get(), np.float32)
    attr.Set(Vt.Vec3fArray.FromNumpy(rest), 1.0)
    attr.Set(Vt.Vec3fArray.FromNumpy(rest * np.float32(1.02)), 10.0)  # a breath
    stage.GetRootLayer().Save()
    out = tmp_path / "out"
    report = api.process(str(shot), str(out), source="/World/Src/Face",
                         targets=["/World/Tgt/Face"])
    assert report.exit_code == 0
    verify = report.outputs["verify"]["/World/Tgt/Face"]
    assert verify["points_animation"] == "held at rest: the mesh's own"
    assert "joint_skinning" not in verify and verify["max_error"] < 1e-4
    wrapper = str(next(out.glob("*.facedt.usda")))
    offsets = read_offsets(wrapper, "/World/Tgt/Face")
    name = max(offsets, key=lambda n: float(np.abs(offsets[n][0]).max()))
    off, on, cache = _bake_pair(wrapper, name, 10.0)
    np.testing.assert_allclose(off, cache, atol=1e-5)  # the breath, as the cache has it
    np.testing.assert_allclose(on - off, offsets[name][0], atol=1e-5)
