"""The output contract a publish hook relies on (issue 13): nothing at the final names unless the
run completed and was verified, report.json always written with its status and validated against
the shipped schema, umask permissions, Stage input, landmark ids as data, progress and cancel,
how the wrapper refers to the input, ``--json`` on success and failure."""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import threading
from pathlib import Path

import numpy as np
import pytest

from facedt_usd import api, cli
from facedt_usd.errors import (
    AuthoringError,
    CancelledError,
    JobError,
    LandmarkIdsError,
    UsageError,
)
from facedt_usd.outputs import STAGING_PREFIX, _sigint_held
from facedt_usd.report import Report
from tests.conftest import validate_report
from tests.test_pipeline import make_shot, read_offsets

pxr = pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom  # noqa: E402

FAST = {"output.review": False}
LAYERS = ("shot.facedt.usda", "shot.facedt.usdc")


def _report(out: Path) -> dict:
    doc = json.loads((out / "report.json").read_text())
    validate_report(doc)
    return doc


def _sublayers(path: str) -> list[str]:
    layer = Sdf.Layer.FindOrOpen(path)
    return list(layer.subLayerPaths)


def _left(out: Path) -> list[str]:
    """Everything in ``out`` but report.json."""
    return sorted(p.name for p in out.iterdir() if p.name != "report.json")


@pytest.fixture(scope="module")
def shot(tmp_path_factory) -> Path:
    return make_shot(tmp_path_factory.mktemp("shot"))


@pytest.fixture(scope="module")
def reference(shot, tmp_path_factory):
    """One complete run of the shot (review images included): the report and its folder."""
    out = tmp_path_factory.mktemp("ref") / "out"
    return api.process(str(shot), str(out)), out


# -- a run that stops leaves nothing at the final names ------------------------------------

STAGES = ("read", "landmarks", "correspondence", "transfer", "author", "verify", "review",
          "commit")


@pytest.mark.parametrize("stage", STAGES)
def test_interrupt_at_any_stage_leaves_only_a_report(shot, reference, tmp_path, stage):
    """KeyboardInterrupt from the progress callback at each stage: the interrupt propagates,
    report.json says "interrupted" at that stage, no output of this run nor of an earlier one
    is left at the final names, no staging folder either."""
    out = tmp_path / "out"
    shutil.copytree(reference[1], out)  # an earlier complete run in the same folder
    seen = []

    def progress(st, done, total, message=""):
        seen.append(st)
        if st == stage:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt) as exc:
        api.process(str(shot), str(out), progress=progress)
    assert stage in seen
    doc = _report(out)
    assert doc["status"] == "interrupted" and doc["exit_code"] == 130
    assert doc["error"]["stage"] == stage and doc["outputs"] == {}
    assert _left(out) == [], _left(out)
    assert exc.value.report.status == "interrupted"


def test_exception_from_the_progress_callback_leaves_a_report(shot, tmp_path):
    class HostError(RuntimeError):
        pass

    def progress(stage, done, total, message=""):
        if stage == "transfer" and done == 0:
            raise HostError("the host application is closing")

    out = tmp_path / "out"
    with pytest.raises(HostError):
        api.process(str(shot), str(out), options=FAST, progress=progress)
    doc = _report(out)
    assert doc["status"] == "failed" and doc["exit_code"] == 1
    assert doc["error"]["error"] == "HostError" and doc["error"]["stage"] == "transfer"
    assert "progress or cancel callback" in doc["error"]["message"]
    assert _left(out) == []


@pytest.mark.parametrize("kind", ["event", "callable"])
def test_cancel_leaves_a_cancelled_report_and_no_outputs(shot, tmp_path, kind):
    event = threading.Event()
    stop_at = "author" if kind == "event" else "landmarks"

    def progress(stage, done, total, message=""):
        if stage == stop_at:
            event.set()  # as another thread would; checked at the next progress call

    cancel = event if kind == "event" else event.is_set
    out = tmp_path / "out"
    with pytest.raises(CancelledError) as exc:
        api.process(str(shot), str(out), options=FAST, progress=progress, cancel=cancel)
    assert exc.value.exit_code == 13
    doc = _report(out)
    assert doc["status"] == "cancelled" and doc["error"]["error"] == "CancelledError"
    assert doc["error"]["stage"] == stop_at
    assert _left(out) == []


def test_a_failed_rerun_removes_the_earlier_layers(shot, reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference[1], out)
    with pytest.raises(UsageError):
        api.process(str(shot), str(out), options={"render.bogus": 1})
    assert _left(out) == [] and _report(out)["exit_code"] == 2


def test_sigint_is_held_back_while_outputs_are_renamed():
    done = []
    # Python's own handler, whatever the test run inherited (a job started in the background
    # by a non-interactive shell starts with SIGINT ignored)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with _sigint_held():
                os.kill(os.getpid(), signal.SIGINT)
                done.append("renames finished")  # not cut short by the signal
    finally:
        signal.signal(signal.SIGINT, before)
    assert done == ["renames finished"]


# -- permissions, determinism, schema ------------------------------------------------------

@pytest.mark.parametrize("mask, file_mode, dir_mode", [(0o022, 0o644, 0o755),
                                                      (0o027, 0o640, 0o750)])
def test_outputs_follow_the_umask(shot, tmp_path, mask, file_mode, dir_mode):
    old = os.umask(mask)
    try:
        report = api.process(str(shot), str(tmp_path / "out"),
                             options={"render.resolution": 128})
    finally:
        os.umask(old)
    out = tmp_path / "out"
    files = [p for p in out.rglob("*") if p.is_file()]
    assert {p.name for p in files} >= {*LAYERS, "report.json", "timings.json", "contact_sheet.png"}
    for p in files:
        assert stat.S_IMODE(p.stat().st_mode) == file_mode, p
    for p in [out, *(p for p in out.rglob("*") if p.is_dir())]:
        assert stat.S_IMODE(p.stat().st_mode) == dir_mode, p
    assert not any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())
    assert report.status == "ok"


def test_report_is_deterministic_and_relative(shot, reference, tmp_path):
    """Same input, same bytes: report.json of a second run into another folder at the same
    depth is identical; its paths are relative to the output folder; timings are apart."""
    first, out1 = reference
    out2 = out1.parent.parent / (out1.parent.name + "-again") / "out"
    again = api.process(str(shot), str(out2))
    assert (out1 / "report.json").read_bytes() == (out2 / "report.json").read_bytes()
    doc = _report(out1)
    assert doc["schema_version"] == 1 and doc["status"] == "ok"
    assert doc["outputs"]["wrapper"] == "shot.facedt.usda"
    assert doc["outputs"]["contact_sheet"] == "review/contact_sheet.png"
    assert doc["faces"]["/World/Tgt/Face"]["review_png"] == "review/World_Tgt_Face.png"
    assert (out1 / doc["inputs"]["stage"]).resolve() == shot.resolve()
    assert "timings" not in doc and "solve_s" not in json.dumps(doc)
    times = json.loads((out1 / "timings.json").read_text())
    assert times["stages"]["transfer"] > 0 and "/World/Tgt/Face" in times["targets"]
    assert Path(again.path("wrapper")).is_file()


def test_the_schema_check_catches_a_bad_report():
    doc = Report().to_dict()
    validate_report(doc)
    for bad in ({**doc, "status": "done"}, {**doc, "extra": 1},
                {**doc, "outputs": {"wrapper": "/abs/shot.facedt.usda"}},
                {k: v for k, v in doc.items() if k != "schema_version"}):
        with pytest.raises(pytest.fail.Exception):
            validate_report(bad)


def test_json_prints_the_same_document_on_success_and_failure(shot, tmp_path, capsys):
    assert cli.main(["process", str(shot), "-o", str(tmp_path / "a"), "--json",
                     "--set", "output.review=false"]) == 0
    ok = json.loads(capsys.readouterr().out)
    assert cli.main(["process", str(shot), "-o", str(tmp_path / "b"), "--json",
                     "--source", "/World/Nope"]) == 4
    failed = json.loads(capsys.readouterr().out)
    assert cli.main(["process", str(shot), "--json", "--bogus-flag"]) == 2
    usage = json.loads(capsys.readouterr().out)
    for doc in (ok, failed, usage):
        validate_report(doc)
    assert list(ok) == list(failed) == list(usage)
    assert ok == json.loads((tmp_path / "a" / "report.json").read_text())
    assert failed == json.loads((tmp_path / "b" / "report.json").read_text())
    assert failed["status"] == usage["status"] == "failed" and usage["exit_code"] == 2


# -- the output folder is checked before any work ------------------------------------------

def _blocked(tmp_path, what):
    out = tmp_path / "out"
    out.mkdir()
    if what == "review":
        (out / "review").write_text("a file where the review folder goes")
    elif what == "report":
        (out / "report.json").mkdir()
    elif what == "layer":
        (out / "shot.facedt.usdc").mkdir()
    return out


@pytest.mark.parametrize("what", ["review", "report", "layer"])
def test_unusable_output_folder_is_refused_before_any_work(shot, tmp_path, capsys, what):
    out = _blocked(tmp_path, what)
    stages = []
    with pytest.raises(AuthoringError) as exc:
        api.process(str(shot), str(out), progress=lambda s, *a: stages.append(s))
    assert set(stages) <= {"read"} and exc.value.exit_code == 9  # no landmark or solve work
    assert str(out) in str(exc.value) and "choose another -o OUTDIR" in str(exc.value)
    code = cli.main(["process", str(shot), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 9 and "Traceback" not in err and "error:" in err


def test_input_composing_a_layer_the_run_would_replace_is_refused(shot, reference, tmp_path):
    """A shot in OUTDIR that sublayers the delta of an earlier run into that same folder: the
    run would replace a layer its own input composes."""
    out = tmp_path / "out"
    shutil.copytree(reference[1], out)
    layer = Sdf.Layer.CreateNew(str(out / "shot.usda"))
    layer.subLayerPaths = ["./shot.facedt.usdc", str(shot.resolve())]
    layer.Save()
    before = (out / "shot.facedt.usdc").read_bytes()
    stages = []
    with pytest.raises(AuthoringError, match="which this run would replace"):
        api.process(str(out / "shot.usda"), str(out), progress=lambda s, *a: stages.append(s))
    assert stages == [] and (out / "shot.usda").is_file()
    assert (out / "shot.facedt.usdc").read_bytes() == before  # what the input composes stays


# -- Stage input, landmark ids as data -----------------------------------------------------

def test_a_stage_opened_from_a_file_reads_that_file(shot, reference, tmp_path):
    stage = Usd.Stage.Open(str(shot))
    report = api.process(stage, str(tmp_path / "out"), options=FAST)
    assert "input" not in report.outputs
    by_path = api.process(str(shot), str(tmp_path / "by_path"), options=FAST)
    assert Path(report.path("delta")).read_bytes() == Path(by_path.path("delta")).read_bytes()
    assert _sublayers(report.path("wrapper")) == _sublayers(by_path.path("wrapper"))


def _expected(reference):
    return read_offsets(reference[0].path("wrapper"), "/World/Tgt/Face")


@pytest.mark.parametrize("how", ["in_memory", "unsaved_edit"])
def test_an_in_memory_stage_is_flattened_beside_the_outputs(shot, reference, tmp_path, how):
    before = shot.read_bytes()
    if how == "in_memory":
        stage = Usd.Stage.CreateInMemory("shot.usda")
        stage.GetRootLayer().TransferContent(Sdf.Layer.FindOrOpen(str(shot)))
    else:
        stage = Usd.Stage.Open(str(shot))
        stage.GetPrimAtPath("/World").SetCustomDataByKey("note", "unsaved")  # dirty layer
    out = tmp_path / "out"
    report = api.process(stage, str(out), options=FAST)
    assert shot.read_bytes() == before
    assert report.outputs["input"] == "shot.facedt.input.usdc"
    assert _sublayers(report.path("wrapper")) == ["./shot.facedt.usdc", "./shot.facedt.input.usdc"]
    got, want = read_offsets(report.path("wrapper"), "/World/Tgt/Face"), _expected(reference)
    assert sorted(got) == sorted(want)
    for name in want:
        np.testing.assert_allclose(got[name][0], want[name][0], atol=1e-6)
    assert _report(out)["inputs"]["stage"] == "shot.facedt.input.usdc"
    if how == "unsaved_edit":
        stage.GetRootLayer().Reload()  # drop the edit; the input file was never written


def test_landmark_ids_as_plain_data(shot, reference, tmp_path):
    stage = Usd.Stage.Open(str(shot))
    authored = stage.GetPrimAtPath("/World/Tgt/Face")
    ids = [int(i) for i in UsdGeom.PrimvarsAPI(authored).GetPrimvar("facedt:landmarks").Get()]
    report = api.process(str(shot), str(tmp_path / "a"), options=FAST,
                         landmarks={"/World/Tgt/Face": ids})
    assert report.faces["/World/Tgt/Face"]["override"] is True
    got, want = read_offsets(report.path("wrapper"), "/World/Tgt/Face"), _expected(reference)
    for name in want:
        np.testing.assert_allclose(got[name][0], want[name][0], atol=1e-6)
    with pytest.raises(JobError, match="not a face of this job"):
        api.process(str(shot), str(tmp_path / "b"), options=FAST,
                    landmarks={"/World/Tgt/Fcae": ids})
    with pytest.raises(LandmarkIdsError, match="landmarks given to the API: expected 68 ids"):
        api.process(str(shot), str(tmp_path / "c"), landmarks={"/World/Tgt/Face": ids[:5]})


# -- how the wrapper refers to the input ---------------------------------------------------

def test_input_path_absolute_lets_the_output_folder_move(shot, reference, tmp_path):
    out = tmp_path / "out"
    report = api.process(str(shot), str(out), options={**FAST, "output.input_path": "absolute"})
    subs = _sublayers(report.path("wrapper"))
    assert subs == ["./shot.facedt.usdc", str(shot.resolve())]
    moved = tmp_path / "published" / "v001"
    moved.parent.mkdir()
    shutil.move(str(out), str(moved))
    got, want = read_offsets(str(moved / "shot.facedt.usda"), "/World/Tgt/Face"), \
        _expected(reference)
    assert sorted(got) == sorted(want)


def test_input_path_relative_is_the_default(reference):
    subs = _sublayers(reference[0].path("wrapper"))
    assert subs[1].startswith("../") and not os.path.isabs(subs[1])


def test_input_path_identifier_is_written_as_given_and_checked(shot, tmp_path, monkeypatch):
    out = tmp_path / "out"
    report = api.process(str(shot.resolve()), str(out),
                         options={**FAST, "output.input_path": "identifier"})
    assert _sublayers(report.path("wrapper"))[1] == str(shot.resolve())
    # an identifier that does not resolve from the output folder is refused, nothing is left
    # ("./shot.usda" is anchored at the wrapper; a bare "shot.usda" would be a search path)
    monkeypatch.chdir(shot.parent)
    bad = tmp_path / "deep" / "er"
    with pytest.raises(AuthoringError, match="would not resolve"):
        api.process("./shot.usda", str(bad), options={**FAST, "output.input_path": "identifier"})
    assert _left(bad) == [] and _report(bad)["status"] == "failed"
    with pytest.raises(UsageError, match="output.input_path"):
        api.process(str(shot), str(tmp_path / "x"), options={"output.input_path": "nearby"})


# -- signals from outside (a farm killing the job, Ctrl-C) ---------------------------------

@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_mid_run_leaves_only_an_interrupted_report(tmp_path, sig, code):
    """The console script on the shipped example, signalled once the transfer has started."""
    import subprocess
    import sys

    example = Path(__file__).resolve().parents[1] / "examples" / "demo" / "shot.usda"
    out = tmp_path / "out"
    # SIGINT as a terminal delivers it, whatever the test run inherited (a job started in the
    # background by a non-interactive shell starts with it ignored, and so would the child)
    proc = subprocess.Popen([sys.executable, "-m", "facedt_usd", "process", str(example), "-o",
                             str(out)], stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        for line in proc.stderr:
            if line.split()[:1] == ["transfer"]:
                proc.send_signal(sig)
                break
        rest = proc.stderr.read()
        assert proc.wait(timeout=120) == code, rest
    finally:
        proc.kill()
    assert "Traceback" not in rest
    doc = _report(out)
    assert doc["status"] == "interrupted" and doc["exit_code"] == code
    assert _left(out) == []


def test_cancel_from_another_thread(shot, tmp_path):
    """The usual host set-up: the run in a worker thread, the cancel set from the UI thread."""
    started, cancel, outcome = threading.Event(), threading.Event(), {}

    def progress(stage, done, total, message=""):
        if stage == "landmarks":
            started.set()

    def work():
        try:
            api.process(str(shot), str(tmp_path / "out"), options=FAST, progress=progress,
                        cancel=cancel)
            outcome["status"] = "ok"
        except CancelledError as exc:
            outcome["status"] = exc.report.status

    worker = threading.Thread(target=work)
    worker.start()
    assert started.wait(60)
    cancel.set()
    worker.join(120)
    assert outcome == {"status": "cancelled"}
    assert _left(tmp_path / "out") == [] and _report(tmp_path / "out")["status"] == "cancelled"
