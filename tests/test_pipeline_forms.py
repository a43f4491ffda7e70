"""Every source form through the whole pipeline: expression-mesh sets and point caches
(UsdSkel BlendShapes are covered by test_pipeline.py)."""

from __future__ import annotations

import numpy as np
import pytest

from facedt_usd import api
from tests.test_pipeline import (
    SHAPES,
    bump,
    ellipsoid,
    read_offsets,
    template_landmarks,
    write_mesh,
)

pxr = pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom  # noqa: E402


def _stage(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    return stage


def _target(stage):
    pts, c, i = ellipsoid(37, 23, radii=(1.1, 1.25, 0.95))
    write_mesh(stage, "/World/Tgt/Face", pts, c, i, template_landmarks(pts))


def test_expression_mesh_set(tmp_path):
    stage = _stage(tmp_path / "expr.usda")
    pts, c, i = ellipsoid(28, 20)
    write_mesh(stage, "/World/Src/Neutral", pts, c, i, template_landmarks(pts))
    for name, centre in SHAPES.items():
        write_mesh(stage, f"/World/Src/Expressions/{name}", pts + bump(pts, centre, 0.15), c, i)
    _target(stage)
    job = stage.DefinePrim("/World/Job", "FaceDTJob")
    job.CreateRelationship("facedt:source").SetTargets([Sdf.Path("/World/Src/Neutral")])
    job.CreateRelationship("facedt:targets").SetTargets([Sdf.Path("/World/Tgt/Face")])
    job.CreateRelationship("facedt:expressions").SetTargets([Sdf.Path("/World/Src/Expressions")])
    stage.GetRootLayer().Save()
    report = api.process(str(tmp_path / "expr.usda"), str(tmp_path / "out"),
                         options={"output.review": False})
    shapes = read_offsets(report.path("wrapper"), "/World/Tgt/Face")
    assert sorted(shapes) == sorted(SHAPES)
    for name in SHAPES:
        assert np.linalg.norm(shapes[name][0], axis=1).max() > 0.02
    assert report.outputs["validation_errors"] == {"wrapper": 0, "delta": 0}


def test_point_cache_becomes_time_sampled_points(tmp_path):
    stage = _stage(tmp_path / "cache.usda")
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(5)
    pts, c, i = ellipsoid(28, 20)
    mesh = write_mesh(stage, "/World/Src/Face", pts, c, i, template_landmarks(pts))
    attr = mesh.GetPointsAttr()
    from pxr import Vt
    frames = {}
    for f in range(1, 6):
        p = pts + bump(pts, (0.4, 0.2, 0.8), 0.04 * (f - 1))
        frames[f] = p
        attr.Set(Vt.Vec3fArray.FromNumpy(p.astype(np.float32)), Usd.TimeCode(f))
    attr.Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))  # default = rest
    _target(stage)
    stage.GetRootLayer().Save()
    report = api.process(str(tmp_path / "cache.usda"), str(tmp_path / "out"),
                         source="/World/Src/Face", targets=["/World/Tgt/Face"],
                         options={"output.review": False})
    out = Usd.Stage.Open(report.path("wrapper"))
    tattr = UsdGeom.Mesh(out.GetPrimAtPath("/World/Tgt/Face")).GetPointsAttr()
    assert list(tattr.GetTimeSamples()) == [1.0, 2.0, 3.0, 4.0, 5.0]
    rest = np.asarray(tattr.Get(Usd.TimeCode.Default()))
    moves = [np.linalg.norm(np.asarray(tattr.Get(f)) - rest, axis=1).max() for f in range(1, 6)]
    assert moves[0] < 1e-6
    assert all(b > a for a, b in zip(moves, moves[1:]))  # the bump grows frame by frame
    assert report.targets["/World/Tgt/Face"]["frames"] == 5
