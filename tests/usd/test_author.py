import hashlib

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from facedt_usd.errors import AuthoringError
from facedt_usd.job import ShapeResult, TargetResult
from facedt_usd.usd.author import write_landmarks_only, write_outputs
from facedt_usd.usd.check import OUTPUT_RULES, verify_outputs
from facedt_usd.usd.read import read_job

from .conftest import fake_results

PROV = {"version": "0.1.0", "input_sha256": "abc", "config": {"render.resolution": 512,
                                                             "weights": [1.0, 500.0]}}
VALIDATION_COUNTS = {}


def digest(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def run(fixtures, name, tmp_path, **kw):
    job = read_job(fixtures / name, **kw)
    res = fake_results(job)
    before = {p.name: digest(p) for p in fixtures.iterdir()}
    out = write_outputs(job, res, str(tmp_path), PROV)
    assert before == {p.name: digest(p) for p in fixtures.iterdir()}, "input written"
    return job, res, out


def check_valid(out):
    for key in ("wrapper", "delta"):
        errs = OUTPUT_RULES.run(out[key])
        VALIDATION_COUNTS[out[key]] = len(errs)
        assert errs == [], errs


@pytest.mark.parametrize("name", ["skel_basic.usda", "zup.usda", "skel_job.usda",
                                  "composed.usda", "expressions.usda"])
def test_authored_shapes_evaluate_with_usdskel(fixtures, tmp_path, name):
    job, res, out = run(fixtures, name, tmp_path)
    report = verify_outputs(out["wrapper"], res, 1e-5)
    for r in res:
        assert report[r.prim_path]["shapes_checked"] == len(r.shapes)
        assert report[r.prim_path]["max_error"] < 1e-5
    check_valid(out)
    stage = Usd.Stage.Open(out["wrapper"])
    assert UsdGeom.GetStageUpAxis(stage) == job.up_axis
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(job.meters_per_unit)
    # the delta holds overs for every input prim; defs only for what it adds
    delta = Usd.Stage.Open(out["delta"])
    for prim in delta.TraverseAll():
        spec = delta.GetRootLayer().GetPrimAtPath(prim.GetPath())
        added = prim.GetTypeName() in ("BlendShape", "Skeleton", "SkelAnimation")
        assert spec.specifier == (Sdf.SpecifierDef if added else Sdf.SpecifierOver), prim


def test_structure_sparse_binding_landmarks(fixtures, tmp_path):
    job, res, out = run(fixtures, "skel_basic.usda", tmp_path)
    stage = Usd.Stage.Open(out["wrapper"])
    tgt = stage.GetPrimAtPath("/World/Tgt/Face")
    b = UsdSkel.BindingAPI(tgt)
    assert list(b.GetBlendShapesAttr().Get()) == ["dense", "sparse", "ib"]
    sparse = UsdSkel.BlendShape(stage.GetPrimAtPath("/World/Tgt/Face/sparse"))
    idx = sparse.GetPointIndicesAttr().Get()
    moved = np.flatnonzero(np.abs(res[0].shapes[1].offsets).sum(1) > 0)
    assert idx is not None and len(idx) == len(moved) < len(job.targets[0].points)
    ib = UsdSkel.BlendShape(stage.GetPrimAtPath("/World/Tgt/Face/ib"))
    assert sorted(i.GetWeight() for i in ib.GetInbetweens()) == pytest.approx([-0.3, 0.5, 1.5])
    assert stage.GetPrimAtPath("/World/Tgt").GetTypeName() == "SkelRoot"
    assert tgt.HasAPI("FaceDTCorrespondenceAPI")
    lm = UsdGeom.PrimvarsAPI(tgt).GetPrimvar("facedt:landmarks")
    assert lm.GetInterpolation() == "constant" and list(lm.Get()) == res[0].landmarks.tolist()
    src = stage.GetPrimAtPath("/World/Src/Face")
    assert src.HasAPI("FaceDTCorrespondenceAPI")
    assert list(UsdGeom.PrimvarsAPI(src).GetPrimvar("facedt:landmarks").Get()) == \
        res[0].source_landmarks.tolist()
    assert tgt.GetRelationship("facedt:correspondence:source").GetTargets() == ["/World/Src/Face"]
    assert tgt.GetAttribute("facedt:schemaVersion").Get() == 1
    cvs = UsdGeom.PrimvarsAPI(tgt).GetPrimvar("facedt:closestSourceVertex")
    assert cvs.GetInterpolation() == "vertex" and len(cvs.Get()) == len(job.targets[0].points)
    data = Usd.Stage.Open(out["delta"]).GetRootLayer().customLayerData["facedt"]
    assert data["version"] == "0.1.0" and data["schemaVersion"] == 1
    assert data["config"]["render.resolution"] == 512


def test_animation_copied_from_source(fixtures, tmp_path):
    job, res, out = run(fixtures, "skel_basic.usda", tmp_path)
    stage = Usd.Stage.Open(out["wrapper"])
    skel = UsdSkel.BindingAPI(stage.GetPrimAtPath("/World/Tgt/Face")).GetInheritedSkeleton()
    anim = UsdSkel.Animation(UsdSkel.BindingAPI(skel.GetPrim()).GetInheritedAnimationSource())
    src_anim = UsdSkel.Animation(stage.GetPrimAtPath("/World/Src/Skel/Anim"))
    attr, sattr = anim.GetBlendShapeWeightsAttr(), src_anim.GetBlendShapeWeightsAttr()
    assert attr.GetTimeSamples() == sattr.GetTimeSamples() == [1.0, 2.0, 3.0, 4.0]
    for t in attr.GetTimeSamples():
        assert list(attr.Get(t)) == pytest.approx(list(sattr.Get(t)))
    report = verify_outputs(out["wrapper"], res, 1e-5)
    assert report["/World/Tgt/Face"]["frames_checked"] == 4


def test_existing_binding_reused(fixtures, tmp_path):
    """A target that already has a skeleton (here: transfer onto a copy of the source
    character's SkelRoot) keeps it and gets our channels appended to its animation."""
    job = read_job(fixtures / "bad_ambiguous.usda", source="/World/Src/Face",
                   targets=["/World/Src2/Face"])
    res = fake_results(job)
    res = [TargetResult(r.prim_path, tuple(ShapeResult("new_" + s.name, s.offsets, s.inbetweens)
                                           for s in r.shapes), r.landmarks, r.source_landmarks,
                        r.source_prim) for r in res]
    out = write_outputs(job, res, str(tmp_path), PROV)
    stage = Usd.Stage.Open(out["wrapper"])
    skel = UsdSkel.BindingAPI(stage.GetPrimAtPath("/World/Src2/Face")).GetInheritedSkeleton()
    assert skel.GetPath() == "/World/Src2/Skel"
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/World/Src2/Skel/Anim"))
    assert list(anim.GetBlendShapesAttr().Get())[:3] == ["dense", "sparse", "ib"]
    assert len(anim.GetBlendShapesAttr().Get()) == 6
    verify_outputs(out["wrapper"], res, 1e-5)
    check_valid(out)


def test_determinism_byte_identical(fixtures, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _, _, out_a = run(fixtures, "skel_basic.usda", a)
    _, _, out_b = run(fixtures, "skel_basic.usda", b)
    for key in ("wrapper", "delta"):
        assert open(out_a[key], "rb").read() == open(out_b[key], "rb").read()
    _, _, out_c = run(fixtures, "skel_basic.usda", a)  # rerun over the previous output
    assert digest(out_c["delta"]) == digest(out_b["delta"])


def test_point_cache_authored(fixtures, tmp_path):
    job = read_job(fixtures / "pointcache.usda")
    t = job.targets[0]
    times = job.source.time_samples[0]
    pts = np.stack([t.points + [0, 0, 0.01 * k] for k in range(len(times))])
    res = [TargetResult(t.prim_path, (), np.full(68, -1), np.full(68, -1), job.source.prim_path,
                        time_samples=(times, pts))]
    out = write_outputs(job, res, str(tmp_path), PROV)
    rep = verify_outputs(out["wrapper"], res, 1e-6)
    assert rep[t.prim_path]["point_cache_max_error"] < 1e-6
    stage = Usd.Stage.Open(out["wrapper"])
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(t.prim_path)).GetPointsAttr()
    assert attr.GetTimeSamples() == [1.0, 2.0, 3.0]
    check_valid(out)


def test_mismatch_is_an_error(fixtures, tmp_path):
    job, res, out = run(fixtures, "skel_basic.usda", tmp_path)
    r = res[0]
    wrong = list(r.shapes)
    wrong[1] = ShapeResult(wrong[1].name, wrong[1].offsets + 0.01, wrong[1].inbetweens)
    bad = [TargetResult(r.prim_path, tuple(wrong), r.landmarks, r.source_landmarks,
                        r.source_prim)]
    with pytest.raises(AuthoringError, match="sparse"):
        verify_outputs(out["wrapper"], bad, 1e-5)


def test_unwritable_outdir_and_bad_results(fixtures, tmp_path):
    job = read_job(fixtures / "skel_basic.usda")
    res = fake_results(job)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(AuthoringError):
        write_outputs(job, res, str(blocker / "out"), PROV)
    r = res[0]
    nan = ShapeResult("dense", np.full_like(r.shapes[0].offsets, np.nan))
    with pytest.raises(AuthoringError, match="finite"):
        write_outputs(job, [TargetResult(r.prim_path, (nan,), r.landmarks, r.source_landmarks,
                                         r.source_prim)], str(tmp_path / "o"), PROV)


def test_an_instance_proxy_target_is_authored_on_its_instance_made_editable(fixtures, tmp_path):
    # an instance proxy takes no overs: the delta makes its instance non-instanceable
    job = read_job(fixtures / "instanced.usda")
    out = write_outputs(job, fake_results(job), str(tmp_path), PROV)
    stage = Usd.Stage.Open(out["wrapper"])
    face = stage.GetPrimAtPath("/World/Inst/Geo/Face")
    assert not face.IsInstanceProxy() and not stage.GetPrimAtPath("/World/Inst").IsInstance()
    assert UsdSkel.BindingAPI(face).GetBlendShapesAttr().Get()
    check_valid(out)


def test_landmarks_only(fixtures, tmp_path):
    job = read_job(fixtures / "skel_basic.usda")
    lm = np.full(68, -1)
    lm[30] = 7
    out = write_landmarks_only(job, {"/World/Tgt/Face": lm, "/World/Src/Face": lm},
                               str(tmp_path), PROV)
    stage = Usd.Stage.Open(out["wrapper"])
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Tgt/Face")).GetPrimvar(
        "facedt:landmarks")
    assert list(pv.Get())[30] == 7
    # read back: the landmarks are picked up as FaceInput.landmarks
    job2 = read_job(out["wrapper"], source="/World/Src/Face", targets=["/World/Tgt/Face"])
    assert job2.targets[0].landmarks[30] == 7
    check_valid(out)


def test_a_rigged_target_of_several_meshes_gets_each_new_channel_once(fixtures, tmp_path):
    """A target whose meshes share its own Skeleton and SkelAnimation (a rigged character of
    several prims): the first mesh authored adds our channels to that animation; the next
    meshes find them there as this run's own, not as a clash."""
    import shutil

    shot = tmp_path / "multipart.usda"
    shutil.copy(fixtures / "multipart.usda", shot)
    stage = Usd.Stage.Open(str(shot))
    stage.DefinePrim("/World/Src2").GetReferences().AddInternalReference("/World/Src")
    stage.GetRootLayer().Save()
    job = read_job(shot, source="/World/Src", targets=["/World/Src2"])
    res = [TargetResult(r.prim_path, tuple(ShapeResult("new_" + s.name, s.offsets, s.inbetweens)
                                           for s in r.shapes), r.landmarks, r.source_landmarks,
                        r.source_prim)
           for r in split_all(job, fake_results(job))]
    assert len(res) > 1
    out = write_outputs(job, res, str(tmp_path / "out"), PROV)
    stage = Usd.Stage.Open(out["wrapper"])
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/World/Src2/Skel/Anim"))
    channels = [str(n) for n in anim.GetBlendShapesAttr().Get()]
    assert len(channels) == len(set(channels))
    assert {"new_" + s.name for s in job.source.blend_shapes} <= set(channels)
    verify_outputs(out["wrapper"], res, 1e-5)


def split_all(job, results):
    from facedt_usd.parts import split_result

    return [r for res, t in zip(results, job.targets)
            for r in (split_result(res, t) if t.parts else [res])]


def test_shape_names_that_make_the_same_prim_name_get_prims_of_their_own(fixtures, tmp_path):
    """``mouth-left``, ``mouth_left`` and ``mouth.left`` are three shapes whose prim names
    (``Tf.MakeValidIdentifier``) are the same: each gets its own BlendShape prim."""
    job = read_job(fixtures / "skel_basic.usda")
    names = ["mouth-left", "mouth_left", "mouth.left"]
    res = [TargetResult(r.prim_path, tuple(ShapeResult(n, s.offsets, s.inbetweens)
                                           for n, s in zip(names, r.shapes)),
                        r.landmarks, r.source_landmarks, r.source_prim)
           for r in fake_results(job)]
    assert all(len(r.shapes) == 3 for r in res)
    out = write_outputs(job, res, str(tmp_path), PROV)
    stage = Usd.Stage.Open(out["wrapper"])
    b = UsdSkel.BindingAPI(stage.GetPrimAtPath(res[0].prim_path))
    assert list(b.GetBlendShapesAttr().Get()) == names
    assert len(set(b.GetBlendShapeTargetsRel().GetTargets())) == 3
    verify_outputs(out["wrapper"], res, 1e-5)


def test_validation_findings_come_in_a_fixed_order(tmp_path):
    """pxr.UsdValidation runs its validators in parallel and reports in no fixed order; the
    rule's findings (and so report.json) are sorted, the same run after run."""
    from pxr import Vt

    from facedt_usd.usd.check import UsdValidationRule

    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    for k in range(6):  # each: a materialBind family that is not a partition (an Error)
        mesh = UsdGeom.Mesh.Define(stage, f"/M{k}")
        mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)])
        mesh.CreateFaceVertexCountsAttr([3, 3])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 1, 3, 2])
        for j in range(2):
            UsdGeom.Subset.CreateGeomSubset(mesh, f"S{j}", UsdGeom.Tokens.face, Vt.IntArray([j]),
                                            "materialBind")
    stage.GetRootLayer().Save()
    runs = [[f.message for f in UsdValidationRule().check(str(tmp_path / "bad.usda"))]
            for _ in range(4)]
    assert len(runs[0]) >= 6 and runs[0] == sorted(runs[0])
    assert all(r == runs[0] for r in runs)
