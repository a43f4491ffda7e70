"""End to end through api.process and the CLI on small generated stages.

Landmarks are given as ``primvars:facedt:landmarks`` on the meshes so the detector is not
involved (the detector has its own tests and the shipped example covers it end to end).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from facedt_usd import api, cli
from facedt_usd.errors import (
    AuthoringError,
    InputError,
    JobError,
    LandmarkError,
    LandmarkIdsError,
    UsageError,
)
from tests.fixtures.make_fixtures import ellipsoid as _ellipsoid
from tests.fixtures.make_fixtures import sparse_blend_shape, template_landmarks

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402


def ellipsoid(nu: int, nv: int, radii=(1.0, 1.3, 0.9)):
    """The fixtures' UV ellipsoid as arrays: points (n, 3), counts (f,), indices (sum,)."""
    pts, counts, idx = _ellipsoid(nu, nv, radii)
    return np.asarray(pts, np.float64), np.asarray(counts), np.asarray(idx)


def bump(points: np.ndarray, centre, amount: float, radius: float = 0.35) -> np.ndarray:
    d = np.linalg.norm(points - np.asarray(centre), axis=1)
    w = np.exp(-(d / radius) ** 2)
    w[w < 1e-3] = 0.0
    return np.outer(w, [0.0, 0.0, amount])


def write_mesh(stage, path, pts, counts, idx, landmarks=None):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
    if landmarks is not None:
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "facedt:landmarks", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.constant)
        pv.Set(Vt.IntArray.FromNumpy(np.asarray(landmarks, np.int32)))
    return mesh


SHAPES = {"bulgeL": (0.4, 0.2, 0.8), "bulgeR": (-0.4, 0.2, 0.8), "chin": (0.0, -0.7, 0.6)}


def make_shot(folder: Path, target_same_as_source: bool = False, z_up_target=False,
              target_res=(37, 23)) -> Path:
    """A source ellipsoid with 3 sparse shapes (one with an inbetween) and a target of another
    tessellation and scale; landmark ids authored on both."""
    src_pts, src_c, src_i = ellipsoid(28, 20)
    if target_same_as_source:
        tgt_pts, tgt_c, tgt_i = src_pts.copy(), src_c, src_i
    else:
        tgt_pts, tgt_c, tgt_i = ellipsoid(*target_res, radii=(1.1, 1.25, 0.95))
    stage = Usd.Stage.CreateNew(str(folder / "shot.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    UsdSkel.Root.Define(stage, "/World/Src")
    mesh = write_mesh(stage, "/World/Src/Face", src_pts, src_c, src_i,
                      template_landmarks(src_pts))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    targets = []
    for name, c in SHAPES.items():
        bs = sparse_blend_shape(stage, f"/World/Src/Face/{name}", bump(src_pts, c, 0.15),
                                0.3 if name == "chin" else None)
        targets.append(bs.GetPath())
    binding.CreateBlendShapesAttr(Vt.TokenArray(list(SHAPES)))
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    skel = UsdSkel.Skeleton.Define(stage, "/World/Src/Skel")
    skel.CreateJointsAttr(Vt.TokenArray([]))
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    tx = UsdGeom.Xform.Define(stage, "/World/Tgt")
    tx.AddTranslateOp().Set(Gf.Vec3d(5, 0, 0))
    tx.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0))
    write_mesh(stage, "/World/Tgt/Face", tgt_pts, tgt_c, tgt_i, template_landmarks(tgt_pts))
    stage.GetRootLayer().Save()
    return folder / "shot.usda"


def _digest(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()
            if p.is_file()}


def read_offsets(wrapper: str, prim: str) -> dict:
    stage = Usd.Stage.Open(wrapper)
    mesh = stage.GetPrimAtPath(prim)
    n = len(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
    b = UsdSkel.BindingAPI(mesh)
    out = {}
    for name, path in zip(b.GetBlendShapesAttr().Get(), b.GetBlendShapeTargetsRel().GetTargets()):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        dense = np.zeros((n, 3))
        off = np.asarray(bs.GetOffsetsAttr().Get())
        idx = bs.GetPointIndicesAttr().Get()
        if idx is not None and len(idx):
            dense[np.asarray(idx)] = off
        else:
            dense[:] = off
        out[name] = (dense, [(ib.GetWeight(), ib.GetOffsets()) for ib in bs.GetInbetweens()])
    return out


def test_process_authors_every_shape_and_leaves_input_untouched(tmp_path):
    shot = make_shot(tmp_path)
    before = _digest(tmp_path)
    out = tmp_path / "out"
    report = api.process(str(shot), str(out), options={"output.review": False})
    assert _digest(tmp_path) == before
    assert report.exit_code == 0
    wrapper = report.path("wrapper")
    shapes = read_offsets(wrapper, "/World/Tgt/Face")
    assert sorted(shapes) == sorted(SHAPES)
    # a bump on the source's left side shows up on the target's left side
    stage = Usd.Stage.Open(wrapper)
    pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Tgt/Face")).GetPointsAttr().Get())
    for name, (cx, cy, _) in SHAPES.items():
        off, _ = shapes[name]
        mag = np.linalg.norm(off, axis=1)
        assert mag.max() > 0.02
        peak = pts[np.argmax(mag)]
        assert np.sign(peak[0]) == np.sign(cx) or cx == 0
        assert np.sign(peak[1]) == np.sign(cy)
    w, ib = shapes["chin"][1][0]
    assert w == pytest.approx(0.5)
    assert report.outputs["verify"]["/World/Tgt/Face"]["max_error"] < 1e-4
    assert report.outputs["validation_errors"] == {"wrapper": 0, "delta": 0}
    data = json.loads((out / "report.json").read_text())
    assert data["exit_code"] == 0
    assert set(data["targets"]["/World/Tgt/Face"]["shapes"]) == set(SHAPES)
    # authored landmark ids: no detector ran for either face
    assert all(f["override"] and f["detector"] is None for f in data["faces"].values())


def test_face_onto_itself_returns_its_own_shapes(tmp_path):
    shot = make_shot(tmp_path, target_same_as_source=True)
    report = api.process(str(shot), str(tmp_path / "out"), source="/World/Src/Face",
                         targets=["/World/Tgt/Face"], options={"output.review": False})
    got = read_offsets(report.path("wrapper"), "/World/Tgt/Face")
    src_pts, _, _ = ellipsoid(28, 20)
    size = np.linalg.norm(src_pts.max(0) - src_pts.min(0))
    for name, c in SHAPES.items():
        want = bump(src_pts, c, 0.15)
        err = np.abs(got[name][0] - want).max()
        assert err < 1e-6 * size, (name, err)  # offsets are stored as float32


def test_a_dense_target_is_solved_on_a_copy_through_the_whole_pipeline(tmp_path):
    # 6,000 target vertices against the source's 560: the skin is solved on a decimated copy
    # (transfer/dense.py) and the authored shapes are the carried result
    shot = make_shot(tmp_path, target_res=(100, 60))
    report = api.process(str(shot), str(tmp_path / "out"),
                         options={"transfer.dense_min_vertices": 0})
    assert report.exit_code == 0
    skin = report.targets["/World/Tgt/Face"]["pieces"][0]
    assert skin["coarse_solve"]["fine_vertices"] > 5800  # the welded skin (the poles are one)
    assert skin["coarse_solve"]["coarse_vertices"] <= 1200
    shapes = read_offsets(report.path("wrapper"), "/World/Tgt/Face")
    stage = Usd.Stage.Open(report.path("wrapper"))
    pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Tgt/Face")).GetPointsAttr().Get())
    for name, (cx, cy, _) in SHAPES.items():
        off, _ = shapes[name]
        mag = np.linalg.norm(off, axis=1)
        assert mag.max() > 0.02 and (mag == 0).sum() > 1000  # a bump: most of the face still
        peak = pts[np.argmax(mag)]
        assert (np.sign(peak[0]) == np.sign(cx) or cx == 0) and np.sign(peak[1]) == np.sign(cy)
    assert report.outputs["verify"]["/World/Tgt/Face"]["max_error"] < 1e-4
    assert (tmp_path / "out" / "review" / "index.html").exists()


def test_outputs_are_byte_identical_on_rerun(tmp_path):
    shot = make_shot(tmp_path)
    a = api.process(str(shot), str(tmp_path / "a"), options={"output.review": False})
    b = api.process(str(shot), str(tmp_path / "b"), options={"output.review": False})
    for key in ("wrapper", "delta"):
        assert Path(a.path(key)).read_bytes() == Path(b.path(key)).read_bytes()


def test_cli_exit_codes(tmp_path, capsys):
    shot = make_shot(tmp_path)
    assert cli.main(["process", str(tmp_path / "missing.usda"), "-o", str(tmp_path / "o")]) == \
        InputError.exit_code
    assert cli.main(["process", str(shot), "--source", "/World/Nope", "-o",
                     str(tmp_path / "o")]) == JobError.exit_code
    err = capsys.readouterr().err
    assert "/World/Nope" in err and "Traceback" not in err
    assert cli.main(["process", str(shot), "--set", "render.bogus=1", "-o",
                     str(tmp_path / "o")]) == UsageError.exit_code
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert cli.main(["process", str(shot), "-o", str(blocker / "out")]) == 9
    assert "output folder" in capsys.readouterr().err
    assert cli.main(["validate", str(shot)]) == 0
    assert json.loads((tmp_path / "o" / "report.json").read_text())["exit_code"] == 2


def test_bad_landmark_override_is_a_landmark_ids_error(tmp_path):
    shot = make_shot(tmp_path)
    bad = tmp_path / "lm.json"
    bad.write_text(json.dumps({"/World/Tgt/Face": [1, 2, 3]}))
    with pytest.raises(LandmarkIdsError, match="/World/Tgt/Face: landmarks JSON .*68 ids"):
        api.process(str(shot), str(tmp_path / "o"), landmarks_json=str(bad))


def test_no_face_found_is_a_landmark_error(tmp_path):
    """An ellipsoid without landmark ids goes to the detector, which must refuse it."""
    src_pts, c, i = ellipsoid(20, 14)
    stage = Usd.Stage.CreateNew(str(tmp_path / "blob.usda"))
    write_mesh(stage, "/Src", src_pts, c, i, template_landmarks(src_pts))
    b = UsdSkel.BindingAPI.Apply(stage.GetPrimAtPath("/Src"))
    bs = UsdSkel.BlendShape.Define(stage, "/Src/s")
    bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(bump(src_pts, (0, 0, 1), 0.1).astype(
        np.float32)))
    b.CreateBlendShapesAttr(Vt.TokenArray(["s"]))
    b.CreateBlendShapeTargetsRel().SetTargets([bs.GetPath()])
    blob, bc, bi = ellipsoid(23, 17)
    write_mesh(stage, "/Props/Blob", blob * [1, 1, 0.3], bc, bi)
    write_mesh(stage, "/Loose", blob, bc, bi)  # at the stage root: nowhere to evaluate shapes
    stage.GetRootLayer().Save()
    with pytest.raises(LandmarkError) as e:
        api.process(str(tmp_path / "blob.usda"), str(tmp_path / "o"), targets=["/Props/Blob"])
    assert str(e.value).startswith("/Props/Blob:")
    assert json.loads((tmp_path / "o" / "report.json").read_text())["exit_code"] == 6
    # refused before any landmark or solve work
    with pytest.raises(AuthoringError, match="not under a SkelRoot") as e:
        api.process(str(tmp_path / "blob.usda"), str(tmp_path / "o2"), targets=["/Loose"])
    report = json.loads((tmp_path / "o2" / "report.json").read_text())
    assert report["exit_code"] == 9 and report["status"] == "failed" and report["faces"] == {}
    assert "landmarks" not in e.value.report.timings
    assert not (tmp_path / "o2" / "timings.json").exists()


def test_console_script_runs_as_a_subprocess(tmp_path):
    shot = make_shot(tmp_path)
    r = subprocess.run([sys.executable, "-m", "facedt_usd", "process", str(shot), "-o",
                        str(tmp_path / "o"), "--set", "output.review=false", "-q"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "shot.facedt.usda").exists()


def test_strict_turns_a_warning_into_exit_code_10(tmp_path, capsys):
    """A zero-area triangle is a warning of the input rules (the run goes on); --strict makes
    it fatal (exit 10) before any landmark or solve work, and the report says so."""
    shot = make_shot(tmp_path)
    stage = Usd.Stage.Open(str(shot))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Tgt/Face"))
    counts = list(mesh.GetFaceVertexCountsAttr().Get()) + [3]
    idx = list(mesh.GetFaceVertexIndicesAttr().Get()) + [0, 0, 1]
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(idx))
    stage.GetRootLayer().Save()
    report = api.validate(str(shot))
    assert report.exit_code == 0
    [warn] = report.warnings()
    assert warn.stage == "mesh-degenerate-triangles" and warn.prim == "/World/Tgt/Face"
    assert f"polygon(s) {len(counts) - 1} " in warn.message
    code = cli.main(["process", str(shot), "-o", str(tmp_path / "strict"), "--strict",
                     "--set", "output.review=false", "--json"])
    assert code == 10
    data = json.loads((tmp_path / "strict" / "report.json").read_text())
    assert data["error"]["error"] == "StrictError" and data["exit_code"] == 10
    assert data["faces"] == {} and data["status"] == "failed"  # stopped before any work
    assert not (tmp_path / "strict" / "shot.facedt.usda").exists()
    assert '"exit_code": 10' in capsys.readouterr().out


def test_a_target_turned_about_its_up_axis_is_squared_up(tmp_path):
    """The same target turned 35° about the up axis in its layer: the run says it squared the
    face up, and the transferred offsets are the unturned run's turned with it (the transfer
    sees the face from its front either way). With the turn switched off the note is gone."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    plain = make_shot(tmp_path / "a")
    turned_shot = make_shot(tmp_path / "b")
    stage = Usd.Stage.Open(str(turned_shot))
    UsdGeom.Xformable(stage.GetPrimAtPath("/World/Tgt")).AddRotateYOp().Set(35.0)
    stage.GetRootLayer().Save()
    opts = {"output.review": False}
    ra = api.process(str(plain), str(tmp_path / "out_a"), options=opts)
    rb = api.process(str(turned_shot), str(tmp_path / "out_b"), options=opts)
    notes = [f.message for f in rb.findings if "squares it up" in f.message]
    assert len(notes) == 1, notes
    deg = float(notes[0].split("turned ")[1].split(" deg")[0])
    assert abs(deg + 35.0) < 3.0  # the ellipsoid's eye points are not quite level
    assert not [f for f in ra.findings if "squares it up" in f.message]
    # squared up exactly both times (the plain face's own 1.2° is under the default 2°)
    ra = api.process(str(plain), str(tmp_path / "out_a0"),
                     options={**opts, "landmarks.frontal_turn_min_deg": 0})
    a = read_offsets(ra.path("wrapper"), "/World/Tgt/Face")
    b = read_offsets(rb.path("wrapper"), "/World/Tgt/Face")
    for name in SHAPES:  # offsets are local: the turn is above the mesh, so they agree
        scale = np.abs(a[name][0]).max()
        assert np.abs(a[name][0] - b[name][0]).max() < 1e-4 * scale, name
    rc = api.process(str(turned_shot), str(tmp_path / "out_c"),
                     options={**opts, "landmarks.frontal_turn_min_deg": 90})
    assert not [f for f in rc.findings if "squares it up" in f.message]
