"""Seed and re-detect through the CLI and the API (issue 11 item 3).

The target is the demo's head turned away from the camera, open at the back, with an inner
lining (the anime failure's geometry); ``landmarks.min_confidence`` set above what the built-in
detector scores on it makes the detector refuse it in every view. Five seed points (given as
``--seed`` flags, a landmarks JSON entry, ``seeds=`` or ``primvars:facedt:seeds``) pick the
view and start the detector: the face is found, its eyes and mouth where the front view's
detection puts them, not mirrored. The source's 68 ids are given (landmarks JSON) so only the
target is detected. Bad seeds are refused (exit 4) by the input rules, before any work.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from facedt_usd import api, cli
from facedt_usd.errors import JobError, LandmarkError

pxr = pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom, Vt  # noqa: E402

SHOT = Path(__file__).resolve().parents[1] / "examples" / "demo" / "shot.usda"
SRC, TGT = "/Shot/Source/Face", "/Shot/Target/Head"
REFUSE = {"landmarks.min_confidence": 0.95}  # the detector scores 0.89-0.92 on these heads


def turned_away_lined_head(path: Path, seeds_primvar=None) -> Path:
    """The demo shot with its target's front half only (open at the back), a lining 0.5 mm
    inside it wound the other way (its own vertices, after the head's), turned 180 degrees
    about the up axis. The head's own vertex ids are unchanged."""
    stage = Usd.Stage.Open(str(SHOT))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(TGT))
    p = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    t = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
    front = t[p[t].mean(axis=1)[:, 1] < 0.5 * (p[:, 1].min() + p[:, 1].max())]  # looks -Y
    tris = np.concatenate([front, front[:, ::-1] + len(p)])
    pts = np.concatenate([p, p + [0.0, 0.0005, 0.0]])
    out = Usd.Stage.CreateNew(str(path))
    out.GetRootLayer().subLayerPaths.append(str(SHOT))
    UsdGeom.SetStageUpAxis(out, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(out, 1.0)
    head = UsdGeom.Mesh(out.OverridePrim(TGT))
    head.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    head.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(tris)))
    head.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(tris.ravel().astype(np.int32)))
    if seeds_primvar is not None:
        UsdGeom.PrimvarsAPI(head).CreatePrimvar(
            "facedt:seeds", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.constant).Set(
            Vt.IntArray(list(seeds_primvar)))
    prim = out.OverridePrim("/Shot/Target")
    prim.CreateAttribute("xformOp:rotateZ", Sdf.ValueTypeNames.Float).Set(180.0)
    prim.CreateAttribute("xformOpOrder", Sdf.ValueTypeNames.TokenArray).Set(
        Vt.TokenArray(["xformOp:translate", "xformOp:rotateZ"]))
    out.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    """The demo's own detection from the front: (source ids, target ids, target points)."""
    out = tmp_path_factory.mktemp("front")
    report = api.landmarks(str(SHOT), str(out))
    stage = Usd.Stage.Open(str(SHOT))
    pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(TGT)).GetPointsAttr().Get(), np.float64)
    ids = {k: np.asarray(v["vertex_ids"]) for k, v in report.faces.items()}
    return ids[SRC], ids[TGT], pts


def five_seeds(truth) -> dict:
    _, t, pts = truth
    return {"eye_right": pts[t[36:42]].mean(0).round(6).tolist(),
            "eye_left": pts[t[42:48]].mean(0).round(6).tolist(),
            "nose_tip": int(t[30]), "mouth_right": int(t[48]), "mouth_left": int(t[54])}


def source_json(folder: Path, truth, **extra) -> str:
    path = folder / "landmarks.json"
    path.write_text(json.dumps({SRC: truth[0].tolist(), **extra}))
    return str(path)


def check_found(face: dict, truth) -> None:
    """Eyes and mouth within 0.15 eye distances of the front detection's, not swapped."""
    _, t, pts = truth
    got = np.asarray(face["vertex_ids"])
    assert face["view"] == "seeds" and face["seeded"] == [
        "eye_right", "eye_left", "nose_tip", "mouth_right", "mouth_left"]
    c = [pts[ids[ids >= 0]].mean(0) for ids in (got[36:42], got[42:48], got[48:68])]
    r = [pts[t[36:42]].mean(0), pts[t[42:48]].mean(0), pts[t[48:68]].mean(0)]
    eye = np.linalg.norm(r[0] - r[1])
    assert max(np.linalg.norm(a - b) for a, b in zip(c, r)) < 0.15 * eye
    assert np.linalg.norm(c[0] - r[0]) < np.linalg.norm(c[0] - r[1])  # not mirrored
    for k in (30, 48, 54):  # the seeded vertices are kept
        assert got[k] == t[k]


def test_refused_face_is_found_with_five_seeds_through_the_cli(tmp_path, truth, capsys):
    shot = turned_away_lined_head(tmp_path / "shot.usda")
    lm = source_json(tmp_path, truth)
    opts = [a for k, v in REFUSE.items() for a in ("--set", f"{k}={v}")]
    code = cli.main(["landmarks", str(shot), "-o", str(tmp_path / "plain"), "-q",
                     "--landmarks-json", lm, *opts])
    assert code == LandmarkError.exit_code  # refused in every view
    assert "seed" in capsys.readouterr().err
    flags = [a for name, v in five_seeds(truth).items() for a in (
        "--seed", f"{TGT}:{name}=" + (",".join(map(repr, v)) if isinstance(v, list) else str(v)))]
    code = cli.main(["landmarks", str(shot), "-o", str(tmp_path / "out"), "-q",
                     "--landmarks-json", lm, *opts, *flags])
    assert code == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    check_found(report["faces"][TGT], truth)
    assert report["faces"][SRC]["override"] and report["faces"][SRC]["seeded"] == []


def test_refused_face_is_found_with_seeds_through_the_api_json_and_primvar(tmp_path, truth):
    shot = turned_away_lined_head(tmp_path / "shot.usda")
    seeds = five_seeds(truth)
    # plain data: two seeds in the landmarks JSON, the other three given to the API
    lm = source_json(tmp_path, truth, **{TGT: {"seeds": {k: seeds[k] for k in
                                                         ("eye_right", "eye_left")}}})
    rest = {k: v for k, v in seeds.items() if k not in ("eye_right", "eye_left")}
    report = api.landmarks(str(shot), str(tmp_path / "api"), landmarks_json=lm,
                           seeds={TGT: rest}, options=REFUSE)
    check_found(report.faces[TGT], truth)
    # the primvar: vertex ids in the fixed order (eye centres: the vertex nearest each)
    _, t, pts = truth
    eyes = [int(np.argmin(np.linalg.norm(pts - pts[t[g]].mean(0), axis=1)))
            for g in (slice(36, 42), slice(42, 48))]
    shot2 = turned_away_lined_head(tmp_path / "shot2.usda",
                                   seeds_primvar=eyes + [int(t[30]), int(t[48]), int(t[54])])
    report = api.landmarks(str(shot2), str(tmp_path / "primvar"),
                           landmarks_json=source_json(tmp_path, truth), options=REFUSE)
    check_found(report.faces[TGT], truth)


def test_bad_seeds_are_refused_before_any_work_naming_prim_and_remedy(tmp_path, capsys):
    bad = ["--seed", f"{TGT}:ear=12", "--seed", f"{TGT}:nose_tip=99999999",
           "--seed", f"{SRC}:nose_tip=abc", "--seed", f"{SRC}:eye_left=4",
           "--seed", "/Shot/Nope:nose_tip=1", "--seed", "/Shot/Nope:eye_left=2"]
    code = cli.main(["validate", str(SHOT), *bad])
    assert code == JobError.exit_code == 4
    out = capsys.readouterr().out
    for words in (f"[error] {TGT}: seeds (--seed", "unknown seed name(s) ear", f"{SRC}:",
                  "neither a vertex id nor [x, y, z]", "/Shot/Nope:",
                  f"valid prims: {SRC}, {TGT}", "eye_right, eye_left, nose_tip"):
        assert words in out, (words, out)
    code = cli.main(["validate", str(SHOT), "--seed", f"{TGT}:nose_tip=99999999",
                     "--seed", f"{TGT}:eye_left=3"])
    assert code == 4 and "outside [0, 10057]" in capsys.readouterr().out
    # process: refused by the input rules, nothing detected, nothing written
    out = tmp_path / "out"
    code = cli.main(["process", str(SHOT), "-o", str(out), "-q", "--seed", f"{TGT}:ear=1",
                     "--seed", f"{TGT}:nose_tip=1"])
    assert code == 4
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "failed" and report["faces"] == {}
    assert "landmarks" not in report.get("timings", {}) and not (out / "review").exists()
    assert [f["stage"] for f in report["findings"] if f["severity"] == "error"] == [
        "landmark-seeds"]
    # a flag that is not PRIM:NAME=VALUE is a usage error
    assert cli.main(["validate", str(SHOT), "--seed", "nose_tip=12"]) == 2


def test_ids_win_over_seeds_with_a_warning(tmp_path, truth):
    lm = source_json(tmp_path, truth)
    report = api.validate(str(SHOT), landmarks_json=lm,
                          seeds={SRC: {"nose_tip": 10, "mouth_left": 20},
                                 TGT: {"nose_tip": 10, "mouth_left": 20}})
    warn = [f for f in report.findings if f.stage == "landmark-seeds"]
    assert [(f.severity, f.prim) for f in warn] == [("warning", SRC)]
    assert "not used" in warn[0].message and "win" in warn[0].message
    assert report.faces[SRC]["seeded"] == [] and report.faces[TGT]["seeded"] == [
        "nose_tip", "mouth_left"]


def test_seed_primvar_that_is_not_five_ids_is_refused(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    stage.GetRootLayer().subLayerPaths.append(str(SHOT))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.PrimvarsAPI(stage.OverridePrim(TGT)).CreatePrimvar(
        "facedt:seeds", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.constant).Set(
        Vt.IntArray([1, 2, 3]))
    stage.GetRootLayer().Save()
    with pytest.raises(JobError) as err:
        api.validate(str(tmp_path / "shot.usda"))
    assert err.value.prim == TGT and "primvars:facedt:seeds" in str(err.value)
    assert "int[5]" in str(err.value) and err.value.exit_code == 4
