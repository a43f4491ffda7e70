"""A target face inside an instance (a character asset referenced ``instanceable``, alone or
inside an instanced crowd): its prims are instance proxies, which take no overs. The output
makes that instance non-instanceable in its delta layer and authors there; the input rules
say so before any work; the prototype's other instances stay instanced and the input files
are untouched."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from facedt_usd import api
from tests.test_pipeline import make_shot, read_offsets

pytest.importorskip("pxr")

from pxr import Sdf, Usd, UsdGeom, UsdSkel  # noqa: E402


def _instanced_shot(folder, nested):
    """make_shot's target moved into ``tgt_asset.usda`` and referenced instanceable twice
    (/World/Tgt, /World/Twin); ``nested``: each reference is to ``crowd.usda``, whose
    /Crowd/Member references the asset instanceable in its turn. Returns (shot, target)."""
    shot = make_shot(folder)
    stage = Usd.Stage.Open(str(shot))
    asset = Usd.Stage.CreateNew(str(folder / "tgt_asset.usda"))
    UsdGeom.SetStageMetersPerUnit(asset, 0.01)
    UsdGeom.SetStageUpAxis(asset, UsdGeom.Tokens.y)
    Sdf.CopySpec(stage.GetRootLayer(), "/World/Tgt", asset.GetRootLayer(), "/Tgt")
    asset.SetDefaultPrim(asset.GetPrimAtPath("/Tgt"))
    asset.GetRootLayer().Save()
    ref, target = "./tgt_asset.usda", "/World/Tgt/Face"
    if nested:
        crowd = Usd.Stage.CreateNew(str(folder / "crowd.usda"))
        UsdGeom.SetStageMetersPerUnit(crowd, 0.01)
        crowd.SetDefaultPrim(UsdGeom.Xform.Define(crowd, "/Crowd").GetPrim())
        member = crowd.DefinePrim("/Crowd/Member")
        member.GetReferences().AddReference("./tgt_asset.usda")
        member.SetInstanceable(True)
        crowd.GetRootLayer().Save()
        ref, target = "./crowd.usda", "/World/Tgt/Member/Face"
    stage.RemovePrim("/World/Tgt")
    for name in ("Tgt", "Twin"):  # (the twin stands where the target does: no target)
        prim = stage.DefinePrim(f"/World/{name}")
        prim.GetReferences().AddReference(ref)
        prim.SetInstanceable(True)
    stage.GetRootLayer().Save()
    return shot, target


def _digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in folder.glob("*.usda")}


@pytest.mark.parametrize("nested", [False, True], ids=["instance", "instance-in-instance"])
def test_a_target_inside_an_instance_is_authored_on_that_instance_alone(tmp_path, nested):
    shot, target = _instanced_shot(tmp_path, nested)
    assert Usd.Stage.Open(str(shot)).GetPrimAtPath(target).IsInstanceProxy()
    before = _digests(tmp_path)
    report = api.process(str(shot), str(tmp_path / "out"), source="/World/Src/Face",
                         targets=[target])
    assert report.exit_code == 0, (report.error, report.findings)
    said = [f for f in report.findings if f.stage == "instances"]
    assert [f.prim for f in said] == ["/World/Tgt"]
    assert said[0].severity == "warning" and target in said[0].message
    assert _digests(tmp_path) == before  # the shot and its assets untouched
    assert report.outputs["verify"][target]["max_error"] < 1e-4  # UsdSkel evaluates them
    wrapper = str(next((tmp_path / "out").glob("*.facedt.usda")))
    stage = Usd.Stage.Open(wrapper)
    face = stage.GetPrimAtPath(target)
    assert not face.IsInstanceProxy()
    assert UsdSkel.BindingAPI(face).GetBlendShapesAttr().Get()
    offsets = read_offsets(wrapper, target)
    assert max(float(np.abs(o[0]).max()) for o in offsets.values()) > 1e-3
    twin = stage.GetPrimAtPath("/World/Twin")
    assert twin.IsInstance()  # the prototype's other instance still shares it
    twin_face = stage.GetPrimAtPath(target.replace("/World/Tgt", "/World/Twin"))
    assert twin_face.IsInstanceProxy() and not UsdSkel.BindingAPI(twin_face).GetBlendShapesAttr(
    ).HasAuthoredValue()
