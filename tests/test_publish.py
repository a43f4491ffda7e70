"""The pyblish plugin pair, run by pyblish's own runner (skipped without pyblish-base; CI
installs the ``[pyblish]`` extra)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("pyblish")
import pyblish.api  # noqa: E402
import pyblish.util  # noqa: E402

from facedt_usd.publish.pyblish_plugins import (  # noqa: E402
    ExtractFaceDTTransfer,
    ValidateFaceDTShot,
)
from tests.conftest import validate_report  # noqa: E402
from tests.test_pipeline import make_shot  # noqa: E402


def _collector(stage, outdir, **extra):
    class CollectShot(pyblish.api.ContextPlugin):
        order = pyblish.api.CollectorOrder

        def process(self, context):
            inst = context.create_instance("hero_face", family="facedt")
            inst.data.update(facedtStage=str(stage), facedtOutdir=str(outdir),
                             facedtOptions={"output.review": False}, **extra)

    return CollectShot


def _errors(context):
    return [(r["plugin"].__name__, str(r["error"])) for r in context.data["results"]
            if r["error"]]


def test_publish_validates_then_extracts(tmp_path):
    shot = make_shot(tmp_path)
    out = tmp_path / "publish" / "hero_face"
    plugins = [_collector(shot, out), ValidateFaceDTShot, ExtractFaceDTTransfer]
    context = pyblish.util.publish(plugins=plugins)
    assert _errors(context) == []
    inst = context[0]
    ran = [r["plugin"].__name__ for r in context.data["results"] if r["instance"] is inst]
    assert ran == ["ValidateFaceDTShot", "ExtractFaceDTTransfer"]
    report = inst.data["facedtReport"]
    validate_report(report)
    assert report["status"] == "ok"
    assert report == json.loads((out / "report.json").read_text())
    assert inst.data["files"] == [str(out / "shot.facedt.usda"), str(out / "shot.facedt.usdc")]
    assert all(Path(f).is_file() for f in inst.data["files"])


def test_a_failing_validation_stops_the_publish_before_extraction(tmp_path):
    shot = make_shot(tmp_path)
    out = tmp_path / "publish" / "hero_face"
    plugins = [_collector(shot, out, facedtSource="/World/Nope"), ValidateFaceDTShot,
               ExtractFaceDTTransfer]
    context = pyblish.util.publish(plugins=plugins)
    errors = _errors(context)
    assert [name for name, _ in errors] == ["ValidateFaceDTShot"]
    assert "/World/Nope" in errors[0][1]
    assert not out.exists()  # the extractor never ran


def test_seeds_reach_the_validation_and_the_run(tmp_path):
    """``facedtSeeds`` is judged by the validator (a bad seed stops the publish, naming it)
    and recorded by the extraction (report inputs.seeds)."""
    shot = make_shot(tmp_path)
    out = tmp_path / "publish" / "hero_face"
    bad = {"/World/Tgt/Face": {"nose": 1, "eye_left": 2}}
    context = pyblish.util.publish(plugins=[_collector(shot, out, facedtSeeds=bad),
                                            ValidateFaceDTShot, ExtractFaceDTTransfer])
    errors = _errors(context)
    assert [name for name, _ in errors] == ["ValidateFaceDTShot"] and "nose" in errors[0][1]
    assert not out.exists()
    good = {"/World/Tgt/Face": {"nose_tip": 1, "mouth_left": 2}}
    context = pyblish.util.publish(plugins=[_collector(shot, out, facedtSeeds=good),
                                            ValidateFaceDTShot, ExtractFaceDTTransfer])
    assert _errors(context) == []
    assert context[0].data["facedtReport"]["inputs"]["seeds"] == {
        "/World/Tgt/Face": {"mouth_left": 2, "nose_tip": 1}}
