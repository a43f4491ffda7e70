"""Lids without an opening, end to end: a source whose blinks close eyes that have no hole in
the mesh (one closed sheet, as a raw scan is) onto a target of the same kind. The eyes' margins
are the skin's paths through their lid landmarks, the blink is held and checked there, the
report says which margins were used and warns per eye that closes so."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facedt_usd import api
from tests.fixtures.make_fixtures import sparse_blend_shape, template_landmarks
from tests.test_pipeline import ellipsoid, write_mesh

pxr = pytest.importorskip("pxr")
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

EYES = {"eye_right": (-0.35, 36), "eye_left": (0.35, 42)}
EYE_Y, HALF_W, HALF_H = 0.35, 0.2, 0.09


def eye_landmarks(points):
    """68 ids: the fixtures' template, with each eye's six points on a hexagon round
    (x, EYE_Y) (iBUG order: 36 outer corner, 37-38 upper, 39 inner corner, 40-41 lower; 42
    inner corner ... 45 outer corner), at the nearest front vertex."""
    ids = np.array(template_landmarks(points))
    front = np.flatnonzero(points[:, 2] > 0.2)
    for cx, first in EYES.values():  # both from the image's left corner, upper arc first
        xs = cx + np.array([-1, -1 / 3, 1 / 3, 1, 1 / 3, -1 / 3]) * HALF_W
        ys = EYE_Y + np.array([0, HALF_H, HALF_H, 0, -HALF_H, -HALF_H])
        for k, (x, y) in enumerate(zip(xs, ys)):
            d = (points[front, 0] - x) ** 2 + (points[front, 1] - y) ** 2
            ids[first + k] = front[np.argmin(d)]
    return ids


def blink(points, cx):
    """(n, 3) offsets: the skin above the eye at ``cx`` comes down onto the lower lid line
    (y = EYE_Y - HALF_H), fading out 0.15 above the upper one."""
    p = points
    across = np.clip(1 - ((p[:, 0] - cx) / (1.2 * HALF_W)) ** 2, 0, None)
    above = p[:, 1] - (EYE_Y - HALF_H)
    fade = np.clip(1 - (above - 2 * HALF_H) / 0.15, 0, 1)
    on = (above > 0) & (p[:, 2] > 0.2)
    off = np.zeros_like(p)
    off[on, 1] = -np.minimum(above[on], 2 * HALF_H) * across[on] * fade[on]
    return off


def make_shot(folder):
    src, sc, si = ellipsoid(90, 64)
    tgt, tc, ti = ellipsoid(77, 55, radii=(1.1, 1.25, 0.95))
    stage = Usd.Stage.CreateNew(str(folder / "shot.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    UsdSkel.Root.Define(stage, "/World/Src")
    mesh = write_mesh(stage, "/World/Src/Face", src, sc, si, eye_landmarks(src))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    names = ["eyeBlink_R", "eyeBlink_L"]
    targets = [sparse_blend_shape(stage, f"/World/Src/Face/{n}", blink(src, cx)).GetPath()
               for n, (cx, _) in zip(names, EYES.values())]
    binding.CreateBlendShapesAttr(Vt.TokenArray(names))
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    skel = UsdSkel.Skeleton.Define(stage, "/World/Src/Skel")
    skel.CreateJointsAttr(Vt.TokenArray([]))
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    UsdGeom.Xform.Define(stage, "/World/Tgt").AddTranslateOp().Set(Gf.Vec3d(5, 0, 0))
    write_mesh(stage, "/World/Tgt/Face", tgt, tc, ti, eye_landmarks(tgt))
    stage.GetRootLayer().Save()
    return folder / "shot.usda"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lidpaths")
    shot = make_shot(folder)
    out = {}
    for key, opts in (("paths", {}), ("off", {"transfer.contact_lid_paths": False})):
        api.process(str(shot), str(folder / key), source="/World/Src/Face",
                    targets=["/World/Tgt/Face"], options=dict(opts, **{"output.review": False}))
        out[key] = json.loads((folder / key / "report.json").read_text())
    return out


def _warnings(report, text):
    return [f["message"] for f in report["findings"]
            if f["severity"] == "warning" and text in f["message"]]


def test_a_blink_on_lids_without_an_opening_is_held_and_checked_on_their_landmark_paths(runs):
    rep = runs["paths"]
    tgt = rep["targets"]["/World/Tgt/Face"]
    assert tgt["pieces"][0]["margins"] == {"eye_left": "landmarks", "eye_right": "landmarks"}
    for shape, eye in (("eyeBlink_L", "eye_left"), ("eyeBlink_R", "eye_right")):
        check = tgt["shapes"][shape]["checks"][eye]
        assert check["source_closure"] > 0.6, check  # the source closes these lids
        assert abs(check["closure"] - check["source_closure"]) < 0.15, check
    warned = _warnings(rep, "no lid opening")
    assert len(warned) == 2 and any("eyeBlink_L" in w and w.startswith("eye_left") for w in warned)
    assert not _warnings(rep, "margins were not found")


def test_without_lid_paths_such_lids_are_neither_held_nor_checked(runs):
    """Switched off, neither face has eye margins (the source's lids have no opening either):
    no rows, no lid checks, no warning about the paths."""
    rep = runs["off"]
    tgt = rep["targets"]["/World/Tgt/Face"]
    assert tgt["pieces"][0]["margins"] == {} and tgt["pieces"][0]["contact_regions"] == []
    assert tgt["shapes"]["eyeBlink_L"]["checks"]["eye_left"] is None
    assert not _warnings(rep, "no lid opening")
    assert runs["paths"]["targets"]["/World/Tgt/Face"]["pieces"][0]["contact_regions"] == [
        "eye_left", "eye_right"]


def test_the_lid_path_warning_reads_shapes_that_do_not_move_a_region():
    """Checks of shapes that leave a region alone carry no closure (None): they neither warn
    nor stop the report (a source whose lip checks are None for its brow shapes)."""
    from facedt_usd.pipeline import _report_lid_paths
    from facedt_usd.report import Report

    pieces = [{"piece": "skin", "margins": {"eye_left": "landmarks", "eye_right": "loop",
                                            "lips": "loop"}}]
    quiet = {"eye_left": {"closure": None, "source_closure": None}, "lips": None}
    closes = {"eye_left": {"closure": 1.1, "source_closure": 1.17},
              "lips": {"closure": None, "source_closure": None}}
    report = Report()
    _report_lid_paths(report, "/T", pieces, [("browDown_L", quiet), ("eyeBlink_L", closes)])
    assert [f.message.split(":")[0] for f in report.findings] == ["eye_left"]
    assert "eyeBlink_L close" in report.findings[0].message
    report = Report()
    _report_lid_paths(report, "/T", pieces, [("browDown_L", quiet)])
    assert report.findings == []
