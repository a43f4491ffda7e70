"""facedt-usd batch: manifest checks, the process pool, resumability, the summary.

Shots are tiny generated ellipsoids with authored landmark ids (about a second each) and the
shipped bad fixtures (fail in a tenth of a second)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from facedt_usd import batch, cli
from facedt_usd.config import Config
from facedt_usd.errors import UsageError

pxr = pytest.importorskip("pxr")
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

from tests.fixtures.make_fixtures import (  # noqa: E402
    ellipsoid,
    mesh,
    sparse_blend_shape,
    template_landmarks,
)

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "tests" / "fixtures" / "usd"


def _with_landmarks(m, pts):
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("facedt:landmarks", pxr.Sdf.ValueTypeNames.IntArray,
                                              UsdGeom.Tokens.constant)
    pv.Set(Vt.IntArray(template_landmarks(pts)))


def tiny_shot(path: Path) -> Path:
    """A source ellipsoid with two sparse shapes and a target of another tessellation, scale
    and position, landmark ids authored on both (no detection): runs in about a second."""
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    UsdSkel.Root.Define(stage, "/World/Src")
    pts, counts, idx = ellipsoid(28, 20)
    src = mesh(stage, "/World/Src/Face", pts, counts, idx)
    _with_landmarks(src, pts)
    names, paths = [], []
    for name, centre in (("bulgeL", (0.4, 0.2, 0.8)), ("chin", (0.0, -0.7, 0.6))):
        w = np.exp(-(np.linalg.norm(pts - np.asarray(centre), axis=1) / 0.35) ** 2)
        w[w < 1e-3] = 0.0
        bs = sparse_blend_shape(stage, f"/World/Src/Face/{name}", np.outer(w, [0, 0, 0.15]))
        names.append(name)
        paths.append(bs.GetPath())
    b = UsdSkel.BindingAPI.Apply(src.GetPrim())
    b.CreateBlendShapesAttr(Vt.TokenArray(names))
    b.CreateBlendShapeTargetsRel().SetTargets(paths)
    tx = UsdGeom.Xform.Define(stage, "/World/Tgt")
    tx.AddTranslateOp().Set(Gf.Vec3d(5, 0, 0))
    tx.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0))
    tpts, tcounts, tidx = ellipsoid(37, 23, radii=(1.1, 1.25, 0.95))
    _with_landmarks(mesh(stage, "/World/Tgt/Face", tpts, tcounts, tidx), tpts)
    stage.GetRootLayer().Save()
    return path


def write_manifest(folder: Path, shots: list, **top) -> Path:
    p = folder / "shots.json"
    p.write_text(json.dumps({"shots": shots, **top}), encoding="utf-8")
    return p


@pytest.fixture
def three_shots(tmp_path):
    """Manifest: two good tiny shots around a bad one (no triangles: exit 5)."""
    tiny_shot(tmp_path / "in" / "a.usda")
    shutil.copy(tmp_path / "in" / "a.usda", tmp_path / "in" / "b.usda")
    shutil.copy(FIXTURES / "bad_no_triangles.usda", tmp_path / "in" / "bad.usda")
    return write_manifest(tmp_path, [
        {"name": "alpha", "shot": "in/a.usda"},
        {"name": "broken", "shot": "in/bad.usda"},
        {"name": "beta", "shot": "in/b.usda", "options": {"render.resolution": 256}},
    ], defaults={"options": {"output.review": False}})


# --- manifest ---------------------------------------------------------------------------------


def test_manifest_lists_every_problem_with_its_entry(tmp_path, capsys):
    tiny_shot(tmp_path / "ok.usda")
    (tmp_path / "ids.json").write_text("{}")
    m = write_manifest(tmp_path, [
        {"name": "ok", "shot": "ok.usda"},
        {"name": "OK", "shot": "ok.usda"},                          # same name ignoring case
        {"name": "no/slash", "shot": "ok.usda"},
        {"name": "gone", "shot": "missing.usda"},
        {"name": "opts", "shot": "ok.usda", "options": {"render.resolutoin": 5}},
        {"name": "typed", "shot": "ok.usda", "options": {"render.resolution": "big"}},
        {"name": "prims", "shot": "ok.usda", "source": "Face", "targets": "/World/Tgt/Face"},
        {"name": "front", "shot": "ok.usda", "front": "up"},
        {"name": "strict", "shot": "ok.usda", "strict": "yes"},
        {"name": "typo", "shot": "ok.usda", "landmark_json": "ids.json"},
        {"name": "noshot"},
        "not an object",
    ])
    out = tmp_path / "out"
    assert batch.main([str(m), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    for needle in ("shots[1] 'OK': name already used by shots[0]",
                   "shots[2] 'no/slash': \"name\" must be",
                   "shots[3] 'gone': \"shot\" 'missing.usda': no such file",
                   "shots[4] 'opts': unknown option 'render.resolutoin'",
                   "shots[5] 'typed': option 'render.resolution' expects a int",
                   "shots[6] 'prims': \"source\" must be an absolute prim path",
                   "shots[6] 'prims': \"targets\" must be a non-empty list",
                   "shots[7] 'front': \"front\" 'up'",
                   "shots[8] 'strict': \"strict\" must be true or false",
                   "shots[9] 'typo': unknown key 'landmark_json'",
                   "shots[10] 'noshot': \"shot\" is missing",
                   "shots[11]: must be an object",
                   "12 problem(s) in the manifest"):
        assert needle in err, needle
    assert "Traceback" not in err
    assert not out.exists()  # checked before anything is written


@pytest.mark.parametrize("text, needle", [
    ("{not json", "not valid JSON"),
    ('["a"]', 'must be a JSON object {"shots"'),
    ('{"shots": []}', '"shots" is empty'),
    ('{"shots": [], "shot": 1}', "unknown top-level key 'shot'"),
    ('{"shots": [{"name": "a", "shot": "x"}], "defaults": {"name": "b"}}',
     "\"defaults\" cannot hold 'name'"),
])
def test_manifest_shape_errors(tmp_path, text, needle):
    p = tmp_path / "m.json"
    p.write_text(text)
    with pytest.raises(UsageError, match="m.json") as exc:
        batch.load_manifest(p)
    assert needle in str(exc.value)
    assert exc.value.exit_code == 2


def test_missing_manifest_and_bad_jobs(tmp_path, capsys):
    assert batch.main([str(tmp_path / "none.json"), "-o", str(tmp_path / "o")]) == 2
    assert "cannot read the manifest" in capsys.readouterr().err
    m = write_manifest(tmp_path, [{"name": "a", "shot": str(FIXTURES / "zup.usda")}])
    assert batch.main([str(m), "-o", str(tmp_path / "o"), "--jobs", "0"]) == 2
    assert "--jobs must be at least 1" in capsys.readouterr().err


def test_defaults_merge_and_paths_resolve_against_the_manifest(tmp_path):
    tiny_shot(tmp_path / "sub" / "s.usda")
    (tmp_path / "sub" / "ids.json").write_text("{}")
    m = write_manifest(tmp_path, [
        {"name": "a", "shot": "sub/s.usda", "options": {"render.resolution": 256}},
        {"name": "b", "shot": "sub/s.usda", "front": "-Y", "strict": True,
         "landmarks_json": "sub/ids.json", "targets": ["/World/Tgt/Face"]},
    ], defaults={"options": {"output.review": False, "render.resolution": 384}, "front": "+Z"})
    a, b = batch.load_manifest(m)
    assert a.shot == str(tmp_path / "sub" / "s.usda") and a.front == "+Z"
    assert dict(a.options) == {"output.review": False, "render.resolution": 256}
    assert b.front == "-Y" and b.strict and b.landmarks_json == str(tmp_path / "sub" / "ids.json")
    assert dict(b.options) == {"output.review": False, "render.resolution": 384}


def test_command_line_is_the_same_run_as_the_api_call(tmp_path):
    """Shot.argv (the farm layer's command) parses to the api_kwargs batch passes."""
    tiny_shot(tmp_path / "s.usda")
    (tmp_path / "ids.json").write_text("{}")
    m = write_manifest(tmp_path, [{
        "name": "a", "shot": "s.usda", "source": "/World/Src/Face",
        "targets": ["/World/Tgt/Face"], "front": "-Y", "strict": True,
        "landmarks_json": "ids.json",
        "seeds": {"/World/Tgt/Face": {"nose_tip": 12, "eye_right": [0.25, 0.5, -1.0]}},
        "options": {"render.resolution": 256, "output.review": False,
                    "correspondence.closest_weights": [1, 50, 500]}}])
    shot, = batch.load_manifest(m)
    argv = shot.argv(tmp_path / "out", executable="facedt-usd")
    assert argv[:2] == ["facedt-usd", "process"]
    args = cli._parser().parse_args(argv[1:])
    kw = shot.api_kwargs()
    assert args.stage == shot.shot and Path(args.outdir) == (tmp_path / "out" / "a").absolute()
    assert (args.source, args.targets, args.front) == (kw["source"], kw["targets"], kw["front"])
    assert (args.landmarks_json, args.strict) == (kw["landmarks_json"], kw["strict"])
    assert Config.from_dict(cli._options(args.options)) == Config.from_dict(kw["options"])
    assert cli._seeds(args.seeds) == kw["seeds"] == {
        "/World/Tgt/Face": {"eye_right": [0.25, 0.5, -1.0], "nose_tip": 12}}


def test_manifest_seeds_are_checked_with_the_rest(tmp_path, capsys):
    tiny_shot(tmp_path / "ok.usda")
    m = write_manifest(tmp_path, [
        {"name": "a", "shot": "ok.usda", "seeds": {"Face": {"nose_tip": 1, "eye_left": 2}}},
        {"name": "b", "shot": "ok.usda", "seeds": {"/World/Tgt/Face": {"nose_tip": 1}}},
        {"name": "c", "shot": "ok.usda",
         "seeds": {"/World/Tgt/Face": {"nose": 1, "eye_left": [1, 2], "eye_right": -3}}},
        {"name": "d", "shot": "ok.usda", "seeds": [1, 2]},
    ])
    assert batch.main([str(m), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    for needle in ("shots[0] 'a': \"seeds\": 'Face' is not an absolute prim path",
                   "shots[1] 'b': \"seeds\" of /World/Tgt/Face: give {",
                   "shots[2] 'c': \"seeds\" of /World/Tgt/Face: unknown seed 'nose'",
                   "shots[2] 'c': \"seeds\" of /World/Tgt/Face: eye_left must be a vertex id",
                   "shots[2] 'c': \"seeds\" of /World/Tgt/Face: eye_right must be a vertex id",
                   "shots[3] 'd': \"seeds\" must be an object",
                   "6 problem(s) in the manifest"):
        assert needle in err, needle


# --- running ------------------------------------------------------------------------------------


def _summary(out: Path) -> dict:
    return json.loads((out / batch.SUMMARY_NAME).read_text())


def test_batch_isolates_a_failure_and_resumes(three_shots, tmp_path, capsys):
    out = tmp_path / "out"
    assert batch.main([str(three_shots), "-o", str(out), "--jobs", "2"]) == 11
    cap = capsys.readouterr()
    s = _summary(out)
    assert [r["name"] for r in s["shots"]] == ["alpha", "broken", "beta"]  # manifest order
    assert [r["status"] for r in s["shots"]] == ["succeeded", "failed", "succeeded"]
    assert [r["exit_code"] for r in s["shots"]] == [0, 5, 0]
    broken = s["shots"][1]
    assert "/World/Tgt/Face" in broken["message"] and broken["outdir"] == "broken"
    assert s["exit_code"] == 11 and s["counts"] == {"failed": 1, "succeeded": 2}
    assert all(r["seconds"] > 0 and r["peak_rss_mb"] > 50 for r in s["shots"])
    assert "broken failed" in cap.err and "alpha succeeded" in cap.err  # progress on stderr
    assert "Traceback" not in cap.err
    shots = batch.load_manifest(three_shots)
    assert batch.verified_outputs(shots[0], out) == (True, "")
    report = json.loads((out / "beta" / "report.json").read_text())
    assert report["config"]["render"]["resolution"] == 256 and not report["config"]["output"][
        "review"]

    wrapper = out / "alpha" / "shot.facedt.usda" if (out / "alpha" / "shot.facedt.usda").exists() \
        else next((out / "alpha").glob("*.facedt.usda"))
    stamp = wrapper.stat().st_mtime_ns
    assert batch.main([str(three_shots), "-o", str(out), "-q"]) == 11
    s = _summary(out)
    assert [r["status"] for r in s["shots"]] == ["skipped", "failed", "skipped"]
    assert wrapper.stat().st_mtime_ns == stamp  # not rewritten

    next((out / "beta").glob("*.facedt.usdc")).unlink()  # a listed output is gone: rerun
    assert batch.main([str(three_shots), "-o", str(out), "-q"]) == 11
    assert [r["status"] for r in _summary(out)["shots"]] == ["skipped", "failed", "succeeded"]

    assert batch.main([str(three_shots), "-o", str(out), "-q", "--force"]) == 11
    assert [r["status"] for r in _summary(out)["shots"]] == ["succeeded", "failed", "succeeded"]
    assert wrapper.stat().st_mtime_ns != stamp


def test_resume_reruns_when_options_or_input_change(tmp_path):
    tiny_shot(tmp_path / "s.usda")
    m = write_manifest(tmp_path, [{"name": "a", "shot": "s.usda",
                                   "options": {"output.review": False}}])
    out = tmp_path / "out"
    shot, = batch.load_manifest(m)
    assert batch.run_batch([shot], out)["shots"][0]["status"] == "succeeded"
    assert batch.verified_outputs(shot, out) == (True, "")
    other, = batch.load_manifest(write_manifest(tmp_path, [
        {"name": "a", "shot": "s.usda", "options": {"output.review": False,
                                                    "render.resolution": 256}}]))
    assert batch.verified_outputs(other, out) == (False,
                                                  "the options differ from the reported run's")
    strict, = batch.load_manifest(write_manifest(tmp_path, [
        {"name": "a", "shot": "s.usda", "strict": True, "options": {"output.review": False}}]))
    assert not batch.verified_outputs(strict, out)[0]
    earlier = os.stat(shot.shot).st_mtime - 5  # the input changed after the run
    os.utime(out / "a" / "report.json", (earlier, earlier))
    assert batch.verified_outputs(shot, out) == (False,
                                                 "s.usda changed after the reported run")
    assert batch.run_batch([shot], out)["shots"][0]["status"] == "succeeded"
    assert batch.verified_outputs(shot, out) == (True, "")


def test_resume_reruns_when_the_seeds_change(tmp_path):
    """Seeds given in the manifest are recorded in the report (inputs.seeds); other seeds
    (or none) are another run."""
    tiny_shot(tmp_path / "s.usda")
    seeds = {"/World/Tgt/Face": {"nose_tip": 3, "mouth_left": 5}}
    shot, = batch.load_manifest(write_manifest(tmp_path, [
        {"name": "a", "shot": "s.usda", "seeds": seeds, "options": {"output.review": False}}]))
    out = tmp_path / "out"
    assert batch.run_batch([shot], out)["shots"][0]["status"] == "succeeded"
    report = json.loads((out / "a" / "report.json").read_text())
    assert report["inputs"]["seeds"] == {"/World/Tgt/Face": {"mouth_left": 5, "nose_tip": 3}}
    assert batch.verified_outputs(shot, out) == (True, "")
    for other_seeds in ({"/World/Tgt/Face": {"nose_tip": 4, "mouth_left": 5}}, None):
        entry = {"name": "a", "shot": "s.usda", "options": {"output.review": False}}
        if other_seeds:
            entry["seeds"] = other_seeds
        other, = batch.load_manifest(write_manifest(tmp_path, [entry]))
        assert batch.verified_outputs(other, out) == (False, "report.json is of other seeds")


def test_summary_only_collects_reports_and_flags_missing(three_shots, tmp_path, capsys):
    out = tmp_path / "out"
    batch.main([str(three_shots), "-o", str(out), "-q"])
    data = json.loads(three_shots.read_text())
    data["shots"].append({"name": "never", "shot": "in/a.usda"})
    three_shots.write_text(json.dumps(data))
    assert batch.main([str(three_shots), "-o", str(out), "--summary-only", "--json"]) == 11
    printed = json.loads(capsys.readouterr().out)
    assert printed == _summary(out)
    assert printed["command"] == "batch-summary"
    rows = {r["name"]: r for r in printed["shots"]}
    assert rows["alpha"]["status"] == rows["beta"]["status"] == "succeeded"
    assert rows["alpha"]["seconds"] > 0  # the run's own total wall time (timings.json)
    assert rows["broken"]["status"] == "failed" and rows["broken"]["exit_code"] == 5
    assert "/World/Tgt/Face: mesh has no polygon" in rows["broken"]["message"]
    assert rows["never"]["status"] == "missing" and rows["never"]["exit_code"] is None
    assert not (out / "never").exists()  # nothing was run


def test_all_good_batch_exits_zero_through_the_main_cli(tmp_path, capsys):
    tiny_shot(tmp_path / "s.usda")
    m = write_manifest(tmp_path, [{"name": "only", "shot": "s.usda",
                                   "options": {"output.review": False}}])
    assert cli.main(["batch", str(m), "-o", str(tmp_path / "out")]) == 0
    outp = capsys.readouterr().out
    assert "only" in outp and "succeeded" in outp
    assert _summary(tmp_path / "out")["exit_code"] == 0


def dying_worker(shot, outdir):
    """Test worker: the process of shot 'crash' dies as if killed; the others succeed."""
    if shot.name == "crash":
        os._exit(3)
    return {"status": "succeeded", "exit_code": 0, "message": "", "seconds": 0.01,
            "peak_rss_mb": 1.0}


def test_a_dead_worker_fails_only_its_own_shot(tmp_path):
    shots = [batch.Shot(index=i, name=n, shot=str(FIXTURES / "zup.usda"))
             for i, n in enumerate(["a", "crash", "b", "c"])]
    s = batch.run_batch(shots, tmp_path / "out", jobs=2, worker=dying_worker)
    status = {r["name"]: (r["status"], r["exit_code"]) for r in s["shots"]}
    assert status == {"a": ("succeeded", 0), "crash": ("failed", 1), "b": ("succeeded", 0),
                      "c": ("succeeded", 0)}
    assert "worker process died" in s["shots"][1]["message"]


def test_interrupt_stops_the_batch_and_marks_shots_pending(tmp_path):
    """SIGINT to the batch process alone (as a hook or a farm's kill would send it): the running
    shot is stopped, the summary says interrupted, exit 130, no traceback, nothing left behind."""
    import signal
    import subprocess
    import sys
    import time

    demo = str(REPO / "examples" / "demo" / "shot.usda")
    m = write_manifest(tmp_path, [{"name": "d1", "shot": demo}, {"name": "d2", "shot": demo}])
    exe = str(Path(sys.executable).with_name("facedt-usd"))
    proc = subprocess.Popen([exe, "batch", str(m), "-o", str(tmp_path / "out")],
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # wait until the first shot is running
        line = proc.stderr.readline()
        lines.append(line)
        if line.startswith("  d1:") or not line:
            break
    os.kill(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    err = "".join(lines) + err
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    s = _summary(tmp_path / "out")
    assert s["interrupted"] and s["exit_code"] == 130
    assert [r["status"] for r in s["shots"]] == ["pending", "pending"]
    assert not list((tmp_path / "out").glob("d*/*.facedt.usd*"))
