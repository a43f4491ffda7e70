"""A face referenced from an asset layer of other units: its millimetres are the asset's unless
the shot scales it to fit; an asset whose units make it no face keeps the shot's."""

from __future__ import annotations

import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

from facedt_usd.usd.rules import STAGE_RULES, JobPlan, StageSubject, face_meshes
from facedt_usd.usd.units import face_units


def _asset(path, mpu, size):
    """An asset layer /Face/Skin: a box-like quad fan `size` units wide, metersPerUnit mpu."""
    st = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(st, mpu)
    face = UsdGeom.Xform.Define(st, "/Face")
    st.SetDefaultPrim(face.GetPrim())
    m = UsdGeom.Mesh.Define(st, "/Face/Skin")
    h = size / 2.0
    m.CreatePointsAttr([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0), (0, 0, h)])
    m.CreateFaceVertexCountsAttr([3, 3, 3, 3])
    m.CreateFaceVertexIndicesAttr([0, 1, 4, 1, 2, 4, 2, 3, 4, 3, 0, 4])
    st.GetRootLayer().Save()


def _shot(tmp_path, asset, mpu, scale=None):
    st = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    UsdGeom.SetStageMetersPerUnit(st, mpu)
    tgt = UsdGeom.Xform.Define(st, "/Shot/Target")
    tgt.GetPrim().GetReferences().AddReference(str(asset))
    if scale is not None:
        tgt.AddScaleOp().Set(Gf.Vec3f(scale, scale, scale))
    st.GetRootLayer().Save()
    return st


def _units(st):
    return face_units(st, face_meshes(st, "/Shot/Target"))


def _findings(st):
    plan = JobPlan(source="/Shot/Target", targets=[])
    return [p for p in STAGE_RULES.run(StageSubject(st, st.GetRootLayer().realPath, plan))
            if p.rule == "layer-units"]


def test_an_unscaled_asset_of_other_units_keeps_its_own_and_warns(tmp_path):
    _asset(tmp_path / "head.usda", 0.1, 2.5)  # 25 cm in decimetres
    st = _shot(tmp_path, tmp_path / "head.usda", 0.01)
    u = _units(st)
    assert u.mismatch and u.believed
    assert u.meters_per_unit == pytest.approx(0.1)
    assert u.wanted_scale == pytest.approx(10.0) and u.found_scale == pytest.approx(1.0)
    (p,) = _findings(st)
    assert p.severity == "warning" and p.prim == "/Shot/Target"
    assert "head.usda" in p.message and "scale the referencing prim by 10" in p.message


def test_a_shot_that_scales_the_asset_to_fit_is_in_its_own_units(tmp_path):
    _asset(tmp_path / "head.usda", 0.1, 2.5)
    st = _shot(tmp_path, tmp_path / "head.usda", 0.01, scale=10.0)
    u = _units(st)
    assert not u.mismatch and u.meters_per_unit == pytest.approx(0.01)
    assert _findings(st) == []


def test_a_half_fitting_scale_gives_the_asset_size_in_shot_units(tmp_path):
    _asset(tmp_path / "head.usda", 0.1, 2.5)
    st = _shot(tmp_path, tmp_path / "head.usda", 0.01, scale=2.0)
    u = _units(st)
    # a shot unit of this face is 1/2 of an asset decimetre: 0.05 m
    assert u.mismatch and u.meters_per_unit == pytest.approx(0.05)


def test_an_asset_whose_units_make_no_face_keeps_the_shots(tmp_path):
    # a DCC writing metersPerUnit 1 over centimetre values: a 25 m head as it claims
    _asset(tmp_path / "head.usda", 1.0, 25.0)
    st = _shot(tmp_path, tmp_path / "head.usda", 0.01)
    u = _units(st)
    assert u.mismatch and not u.believed and u.meters_per_unit == pytest.approx(0.01)
    (p,) = _findings(st)
    assert p.severity == "info" and "would not be face-sized" in p.message


def test_a_face_in_the_root_layer_or_an_asset_without_units_is_the_stages(tmp_path):
    st = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(st, 0.01)
    UsdGeom.Mesh.Define(st, "/Shot/Target/Skin").CreatePointsAttr([(0, 0, 0), (20, 0, 0)])
    assert not _units(st).mismatch
    lay = Sdf.Layer.CreateNew(str(tmp_path / "plain.usda"))  # authors no metersPerUnit
    Usd.Stage.Open(lay)
    sub = Usd.Stage.Open(lay)
    UsdGeom.Mesh.Define(sub, "/Face/Skin").CreatePointsAttr([(0, 0, 0), (0.25, 0, 0)])
    sub.SetDefaultPrim(sub.GetPrimAtPath("/Face"))
    lay.Save()
    st2 = _shot(tmp_path, tmp_path / "plain.usda", 1.0)
    assert not _units(st2).mismatch


@pytest.mark.parametrize("size, mpu, authored, warned", [
    (0.25, 0.01, True, True),    # a head written in metres into a centimetre stage: 2.5 mm
    (0.25, None, False, True),   # the same, the stage authoring no metersPerUnit (USD's cm)
    (25.0, 1.0, True, True),     # in centimetres into a metre stage: 25 m
    (25.0, 0.01, True, False),   # as it should be
    (2.0, 0.01, True, False),    # a 2 cm creature (or a test blob) is not flagged
])
def test_a_face_of_no_size_in_the_stage_s_own_units_is_warned_of(tmp_path, size, mpu, authored,
                                                                   warned):
    _asset(tmp_path / "head.usda", 0.01, size)
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "head.usda"))
    layer.pseudoRoot.ClearInfo("metersPerUnit")  # the asset in the stage's units
    layer.Save()
    st = _shot(tmp_path, tmp_path / "head.usda", mpu or 0.01)
    if mpu is None:
        st.GetRootLayer().pseudoRoot.ClearInfo("metersPerUnit")
    u = _units(st)
    assert not u.mismatch and u.extent_m == pytest.approx(size * (mpu or 0.01))
    found = _findings(st)
    assert bool(found) == warned
    if warned:
        (p,) = found
        assert p.severity == "warning" and p.prim == "/Shot/Target"
        assert ("stage authors none" in p.message) == (not authored)
        assert "metersPerUnit 1 makes it 250 mm" in p.message or \
            "metersPerUnit 0.01 makes it 250 mm" in p.message
