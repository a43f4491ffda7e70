"""A target that already has blend shapes named as the source's (``output.existing_shapes``):
refused before any work by default, its own shapes replaced or kept on request."""

from __future__ import annotations

import numpy as np
import pytest

from facedt_usd import api
from facedt_usd.errors import AuthoringError
from tests.fixtures.make_fixtures import sparse_blend_shape
from tests.test_pipeline import _digest, make_shot, read_offsets

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom, UsdSkel  # noqa: E402

TGT = "/World/Tgt/Face"
OPTS = {"output.review": False}
JOB = {"source": "/World/Src/Face", "targets": [TGT]}


def _rig_target(shot, names=("chin", "smirk")) -> dict:
    """Bind shapes of its own to the shot's target; {name: dense (n, 3) offsets}."""
    stage = Usd.Stage.Open(str(shot))
    mesh = stage.GetPrimAtPath(TGT)
    pts = np.asarray(UsdGeom.Mesh(mesh).GetPointsAttr().Get(), np.float64)
    own, paths = {}, []
    for k, name in enumerate(names):
        off = np.zeros_like(pts)
        off[k * 7:k * 7 + 5] = [0.0, 0.02 * (k + 1), 0.01]
        paths.append(sparse_blend_shape(stage, f"{TGT}/{name}", off).GetPath())
        own[name] = off
    binding = UsdSkel.BindingAPI.Apply(mesh)
    binding.CreateBlendShapesAttr(list(names))
    binding.CreateBlendShapeTargetsRel().SetTargets(paths)
    stage.GetRootLayer().Save()
    return own


def test_a_target_with_the_source_shape_names_is_refused_before_any_work(tmp_path):
    shot = make_shot(tmp_path)
    _rig_target(shot)
    before = _digest(tmp_path)
    with pytest.raises(AuthoringError, match="existing_shapes") as err:
        api.process(str(shot), str(tmp_path / "out"), options=OPTS, **JOB)
    assert TGT in str(err.value) and "chin" in str(err.value)
    assert "smirk" not in str(err.value)  # only the names that clash
    rep = err.value.report
    assert "landmarks" not in rep.timings and "transfer" not in rep.timings
    assert [f.stage for f in rep.findings if f.severity == "error"] == ["existing-shapes"]
    assert _digest(tmp_path) == before
    with pytest.raises(AuthoringError, match="existing_shapes"):  # validate says the same
        api.validate(str(shot), **JOB)
    rep = api.validate(str(shot), options={"output.existing_shapes": "keep"}, **JOB)
    assert rep.faces[TGT]["existing_shapes"] == ["chin", "smirk"]
    assert [f.stage for f in rep.findings] == ["existing-shapes"]


def test_replace_puts_the_transferred_shape_in_the_place_of_the_targets_own(tmp_path):
    shot = make_shot(tmp_path)
    own = _rig_target(shot)
    plain = api.process(str(make_shot(tmp_path / "plain")), str(tmp_path / "plain_out"),
                        options=OPTS)
    before = _digest(tmp_path)
    rep = api.process(str(shot), str(tmp_path / "out"),
                      options={**OPTS, "output.existing_shapes": "replace"}, **JOB)
    assert _digest(tmp_path) == before  # the target's own shapes are not touched in its file
    wrapper = str(tmp_path / "out" / rep.outputs["wrapper"])
    stage = Usd.Stage.Open(wrapper)
    b = UsdSkel.BindingAPI(stage.GetPrimAtPath(TGT))
    names = [str(n) for n in b.GetBlendShapesAttr().Get()]
    assert names == ["chin", "smirk", "bulgeL", "bulgeR"]
    targets = dict(zip(names, map(str, b.GetBlendShapeTargetsRel().GetTargets())))
    assert targets["chin"] == f"{TGT}/chin_facedt" and targets["smirk"] == f"{TGT}/smirk"
    got = read_offsets(wrapper, TGT)
    ref = read_offsets(str(tmp_path / "plain_out" / plain.outputs["wrapper"]), TGT)
    np.testing.assert_allclose(got["chin"][0], ref["chin"][0], atol=1e-6)  # ours, not its own
    np.testing.assert_allclose(got["smirk"][0], own["smirk"], atol=1e-6)
    old = UsdSkel.BlendShape(stage.GetPrimAtPath(f"{TGT}/chin"))  # still there, unbound
    assert len(old.GetPointIndicesAttr().Get()) == 5
    assert rep.targets[TGT]["shapes"]["chin"]["existing"] == "replaced"
    assert "existing" not in rep.targets[TGT]["shapes"]["bulgeL"]
    assert rep.outputs["verify"][TGT]["shapes_checked"] == 3


def test_keep_leaves_the_targets_own_shape_bound_and_authors_the_others(tmp_path):
    shot = make_shot(tmp_path)
    own = _rig_target(shot)
    rep = api.process(str(shot), str(tmp_path / "out"),
                      options={**OPTS, "output.existing_shapes": "keep"}, **JOB)
    wrapper = str(tmp_path / "out" / rep.outputs["wrapper"])
    got = read_offsets(wrapper, TGT)
    assert list(got) == ["chin", "smirk", "bulgeL", "bulgeR"]
    np.testing.assert_allclose(got["chin"][0], own["chin"], atol=1e-6)
    assert np.abs(got["bulgeL"][0]).max() > 0
    assert rep.targets[TGT]["shapes"]["chin"]["existing"] == "kept"
    assert rep.outputs["verify"][TGT]["shapes_checked"] == 2
    stage = Usd.Stage.Open(wrapper)
    anim = [p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)
            and str(p.GetPath()).startswith("/World/Tgt")]
    channels = [str(n) for n in UsdSkel.Animation(anim[0]).GetBlendShapesAttr().Get()]
    assert "chin" not in channels and {"bulgeL", "bulgeR"} <= set(channels)


def test_a_bad_existing_shapes_value_is_a_usage_error():
    from facedt_usd.config import Config
    from facedt_usd.errors import UsageError

    with pytest.raises(UsageError, match="existing_shapes"):
        Config.from_dict({"output.existing_shapes": "merge"})


def test_a_target_binding_without_its_api_keeps_its_names(tmp_path):
    """skel:blendShapes authored without SkelBindingAPI (older exporters) is a binding all the
    same: the target's own names stay listed beside ours, not overwritten."""
    shot = make_shot(tmp_path)
    _rig_target(shot, names=("smirk",))
    layer = pxr.Sdf.Layer.FindOrOpen(str(shot))
    layer.GetPrimAtPath(TGT).ClearInfo("apiSchemas")
    layer.Save()
    rep = api.process(str(shot), str(tmp_path / "out"), options=OPTS, **JOB)
    got = read_offsets(str(tmp_path / "out" / rep.outputs["wrapper"]), TGT)
    assert list(got) == ["smirk", "bulgeL", "bulgeR", "chin"]
