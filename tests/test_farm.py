"""facedt-usd farm --engine opencue: the job spec PyOutline writes, and each layer's command run
here as a render node would run it (there is no Cuebot on this machine)."""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from facedt_usd import batch, farm
from tests.test_batch import FIXTURES, REPO, tiny_shot, write_manifest

pytest.importorskip("outline", reason="needs the [farm] extra (opencue-pyoutline)")

EXE = str(Path(sys.executable).with_name("facedt-usd"))


@pytest.fixture
def manifest(tmp_path):
    """The shipped demo, a tiny generated shot and a bad one (exit 5)."""
    tiny_shot(tmp_path / "in" / "tiny.usda")
    shutil.copy(FIXTURES / "bad_no_triangles.usda", tmp_path / "in" / "bad.usda")
    return write_manifest(tmp_path, [
        {"name": "demo", "shot": str(REPO / "examples" / "demo" / "shot.usda")},
        {"name": "tiny", "shot": "in/tiny.usda", "front": "+Z",
         "options": {"output.review": False}},
        {"name": "bad", "shot": "in/bad.usda"},
    ])


def _spec(manifest, out, *extra) -> Path:
    spec = manifest.parent / "job.xml"
    assert farm.main([str(manifest), "-o", str(out), "--engine", "opencue", "--spec-out",
                      str(spec), "--executable", EXE, *extra]) == 0
    return spec


def test_spec_has_one_layer_per_shot_and_a_summary_after_them(manifest, tmp_path):
    out = tmp_path / "out"
    root = ET.parse(_spec(manifest, out, "--show", "facedt", "--memory", "6g")).getroot()
    assert root.findtext("show") == "facedt"
    job = root.find("job")
    assert job.get("name") == "facedt_shots"
    layers = job.findall("layers/layer")
    assert [lay.get("name") for lay in layers] == ["shot_demo", "shot_tiny", "shot_bad",
                                                   "summary"]
    shots = batch.load_manifest(manifest)
    for lay, shot in zip(layers, shots):
        assert shlex.split(lay.findtext("cmd")) == shot.argv(out, EXE)  # the batch's own run
        assert lay.findtext("range") == "1" and lay.findtext("memory") == "6g"
        assert lay.get("type") == "Render"
    assert shlex.split(layers[-1].findtext("cmd")) == [EXE, "batch", str(manifest), "-o",
                                                       str(out), "--summary-only"]
    deps = [(d.findtext("deplayer"), d.findtext("onlayer"), d.get("type"))
            for d in root.findall("depends/depend")]
    assert deps == [("summary", f"shot_{s.name}", "LAYER_ON_LAYER") for s in shots]
    assert not out.exists()  # building the spec writes no outputs


def test_spec_is_deterministic(manifest, tmp_path, capsys):
    a = _spec(manifest, tmp_path / "out").read_bytes()
    b = _spec(manifest, tmp_path / "out").read_bytes()
    assert a == b
    capsys.readouterr()
    assert farm.main([str(manifest), "-o", str(tmp_path / "out"), "--engine", "opencue",
                      "--executable", EXE]) == 0
    assert capsys.readouterr().out.encode() == a  # without --spec-out: the same spec on stdout


def _run(cmd: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    return subprocess.run(shlex.split(cmd), capture_output=True, text=True, env=env, timeout=600)


def test_each_layer_command_produces_its_shots_outputs(manifest, tmp_path):
    out = tmp_path / "out"
    root = ET.parse(_spec(manifest, out)).getroot()
    cmds = {lay.get("name"): lay.findtext("cmd") for lay in root.findall("job/layers/layer")}
    shots = {s.name: s for s in batch.load_manifest(manifest)}
    codes = {}
    for name in ("shot_demo", "shot_tiny", "shot_bad"):  # as the farm would, one by one
        proc = _run(cmds[name])
        codes[name] = proc.returncode
        assert "Traceback" not in proc.stderr
    assert codes == {"shot_demo": 0, "shot_tiny": 0, "shot_bad": 5}
    for name in ("demo", "tiny"):
        assert batch.verified_outputs(shots[name], out) == (True, "")
    assert (out / "demo" / "review" / "contact_sheet.png").is_file()
    summary = _run(cmds["summary"])
    assert summary.returncode == batch.EXIT_SOME_FAILED
    data = json.loads((out / batch.SUMMARY_NAME).read_text())
    assert [(r["name"], r["status"], r["exit_code"]) for r in data["shots"]] == [
        ("demo", "succeeded", 0), ("tiny", "succeeded", 0), ("bad", "failed", 5)]
    # the local batch of the same manifest finds the farm's outputs verified and skips them,
    assert batch.main([str(manifest), "-o", str(out), "-q"]) == batch.EXIT_SOME_FAILED
    assert [r["status"] for r in json.loads((out / batch.SUMMARY_NAME).read_text())["shots"]] \
        == ["skipped", "skipped", "failed"]
    # and, forced, writes the same bytes as the farm's command line did
    delta = out / "tiny" / "tiny.facedt.usdc"
    before = hashlib.sha256(delta.read_bytes()).hexdigest()
    rerun = batch.run_batch([shots["tiny"]], out, force=True)
    assert rerun["shots"][0]["status"] == "succeeded"
    assert hashlib.sha256(delta.read_bytes()).hexdigest() == before


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_submit_without_a_cuebot_is_a_clear_error(manifest, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CUEBOT_HOSTS", f"127.0.0.1:{_closed_port()}")  # nothing listens there
    spec = tmp_path / "job.xml"
    code = farm.main([str(manifest), "-o", str(tmp_path / "out"), "--engine", "opencue",
                      "--spec-out", str(spec), "--submit"])
    err = capsys.readouterr().err
    assert code == 12
    assert "the Cuebot did not take the job" in err and "CUEBOT_HOSTS" in err
    assert "Traceback" not in err
    assert spec.is_file()  # the spec is kept for a later submission


def test_farm_refuses_a_bad_manifest_or_engine(tmp_path, capsys):
    m = write_manifest(tmp_path, [{"name": "x y", "shot": "nowhere.usda"}])
    assert farm.main([str(m), "-o", str(tmp_path / "o"), "--engine", "opencue"]) == 2
    err = capsys.readouterr().err
    assert "shots[0] 'x y'" in err and "no such file" in err
    assert farm.main([str(m), "-o", str(tmp_path / "o"), "--engine", "deadline"]) == 2
    assert "invalid choice: 'deadline'" in capsys.readouterr().err
