"""The pipeline contract on a corpus of script-made bad, odd and hostile shots (issue 13).

Every case (tests/contract/shots.py) is built from one tiny fixture in its own folder and run
through the console script in-process. Each asserts: the documented exit code; a message that
names the prim or file (and the remedy words); no traceback; the input files unchanged; on
failure nothing at the final output names; and for a ``process`` refusal that ``validate``
refuses the shot with the same code (it runs the same checks before any solve).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest

pytest.importorskip("pxr")

from facedt_usd import cli  # noqa: E402
from tests.contract.shots import CASES, base_shot, copy_base  # noqa: E402


@pytest.fixture(scope="session")
def base(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("contract-base")
    base_shot(folder)
    return folder


def _hashes(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and "out" not in p.parts}


def _run(command, stage, args, capsys):
    code = cli.main([command, str(stage), *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_corpus_is_large_enough():
    assert len(CASES) >= 75
    assert len({c.name for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_case(case, base, tmp_path, capsys):
    folder = tmp_path / case.name
    copy_base(base, folder)
    case.make(folder)
    before = _hashes(folder)
    args = [a.replace("{dir}", str(folder)) for a in case.args]
    if case.command == "process":
        args += ["--set", "output.review=false", "-q"]
    code, out, err = _run(case.command, folder / case.stage, args, capsys)
    assert "Traceback" not in out + err
    assert code == case.code, err
    for word in case.words:
        assert word in err, (word, err)
    if code:
        assert "facedt-usd: error: " in err, err
    assert _hashes(folder) == before  # inputs never written
    outdir = folder / ("blocker/out" if "blocker" in " ".join(args) else "out")
    if code and case.command == "process":
        for name in ("shot.facedt.usda", "shot.facedt.usdc"):
            p = outdir / name
            assert not p.is_file(), p
    if code and case.command == "process" and outdir.is_dir():
        import json

        if (outdir / "report.json").is_file():  # how the run ended, when it can be written
            assert json.loads((outdir / "report.json").read_text())["exit_code"] == code
    if not code and case.command == "process":
        assert (outdir / "shot.facedt.usda").is_file() and (outdir / "report.json").is_file()
    if case.warn_rule:
        code, out, _ = _run("validate", folder / case.stage, ["--json"], capsys)
        assert code == 0 and f'"stage": "{case.warn_rule}"' in out
    if case.command == "process" and case.same_in_validate and code:
        vargs = [a for a in args if a not in ("-q",)]
        vargs = _strip(vargs, ("-o", "--set"))
        vcode, _, verr = _run("validate", folder / case.stage, vargs, capsys)
        assert vcode == code, verr


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="permissions do not bind root")
def test_non_writable_output_folder(base, tmp_path, capsys):
    folder = tmp_path / "ro"
    copy_base(base, folder)
    out = folder / "out"
    out.mkdir()
    out.chmod(0o555)
    try:
        code, _, err = _run("process", folder / "shot.usda", ["-o", str(out), "-q"], capsys)
    finally:
        out.chmod(0o755)
    assert code == 9 and "not writable" in err and str(out) in err


def _strip(args, flags):
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
            continue
        if a in flags:
            skip = True
            continue
        out.append(a)
    return out


def test_validate_json_lists_every_problem_at_once(base, tmp_path, capsys):
    """Independent problems on one shot: validate reports them all at once, in rule order,
    and exits with the first one's code; a stage problem stops the mesh rules."""
    import json

    from tests.contract.shots import SRC, TGT, _blend, _landmarks, _set_points, _set_topology

    folder = tmp_path / "many"
    copy_base(base, folder)
    _set_points(TGT, lambda p: p.__setitem__((3, 0), float("nan")) or p)(folder)
    _landmarks(__import__("pxr").Vt.IntArray([1, 2]))(folder)
    _set_topology(SRC, counts=lambda c, i: list(c) + [3],
                  indices=lambda c, i: list(i) + [0, 0, 1])(folder)
    _blend(lambda bs, s: bs.GetInbetween("half").SetWeight(1.0), "chin")(folder)
    code, out, err = _run("validate", folder / "shot.usda", ["--json"], capsys)
    report = json.loads(out)
    assert code == 4 and report["exit_code"] == 4
    assert [f["stage"] for f in report["findings"]] == ["blend-shapes"]
    _blend(lambda bs, s: bs.GetInbetween("half").SetWeight(0.5), "chin")(folder)
    code, out, err = _run("validate", folder / "shot.usda", ["--json"], capsys)
    report = json.loads(out)
    found = [(f["stage"], f["severity"], f["prim"]) for f in report["findings"]]
    assert code == 5 and report["exit_code"] == 5
    assert found == [("mesh-degenerate-triangles", "warning", SRC),
                     ("mesh-finite-points", "error", TGT),
                     ("landmark-primvar", "error", TGT)]
    assert "(point 3)" in err and "1 more problem" in err
