"""The run's review end to end on a small generated shot: every shape has its image, the page
lists them all and needs nothing outside the review folder; in headless Chromium (skipped when
it is not installed) the page's script runs without an error and builds the grid."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from facedt_usd import api
from facedt_usd.review.page import render_page
from facedt_usd.review.run import page_data

pytest.importorskip("pxr")
pytest.importorskip("OpenImageIO")

from tests.test_pipeline import SHAPES, make_shot  # noqa: E402


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("review")
    shot = make_shot(tmp)
    out = tmp / "out"
    report = api.process(str(shot), str(out))
    return report, out


def _page_json(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="run-data">(.*?)</script>', html, re.S)
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_every_shape_has_an_image_and_the_page_lists_it(run):
    report, out = run
    review = out / "review"
    page = review / "index.html"
    assert report.outputs["review_page"] == "review/index.html"  # paths relative to OUTDIR
    html = page.read_text(encoding="utf-8")
    data = _page_json(html)
    (tgt,) = data["targets"]
    assert [s["name"] for s in tgt["shapes"]] == list(SHAPES)
    import cv2

    for s in tgt["shapes"]:
        img = cv2.imread(str(review / s["image"]))
        assert img is not None and img.shape[0] > 100, s
        assert report.targets[tgt["prim"]]["shapes"][s["name"]]["review_png"] == \
            f"review/{s['image']}"
    # self-contained: no http(s) and no absolute file reference; every local src exists
    assert "http://" not in html and "https://" not in html
    for src in re.findall(r'(?:src|data-labels|data-plain)="([^"]+)"', html):
        assert not src.startswith(("/", "file:")) and (review / src).exists(), src
    for face in report.faces.values():
        assert (out / face["review_png"]).exists()
        assert (out / face["review_png"].replace(".png", "_points.png")).exists()
    assert (review / "contact_sheet.png").exists()
    assert report.timings["review_shapes"] > 0
    # the target is twice the source's size (an Xform scale): each face its own colour scale,
    # and the run says so
    notes = [f for f in report.findings if f.stage == "review"]
    assert len(notes) == 1 and notes[0].severity == "info" and "units" in notes[0].message


def test_same_run_same_review_bytes(run, tmp_path):
    report, out = run
    shot = next(p for p in out.parent.iterdir() if p.suffix == ".usda")
    again = out.parent / "again"  # a sibling: the page shows the stage relative to OUTDIR
    api.process(str(shot), str(again))
    files = sorted((out / "review").rglob("*.png")) + [out / "review" / "index.html"]
    for p in files:
        q = again / "review" / p.relative_to(out / "review")
        a, b = p.read_bytes(), q.read_bytes()
        k = next((i for i in range(min(len(a), len(b))) if a[i] != b[i]), -1)
        assert a == b, (p.name, a[max(k - 120, 0):k + 40], b[max(k - 120, 0):k + 40])


def test_page_handles_absent_and_partial_checks():
    report = {"command": "process", "inputs": {"stage": "s.usda", "targets": ["/T"]},
              "exit_code": 0, "faces": {}, "findings": [],
              "targets": {"/T": {"source": "/S", "shapes": {
                  "a": {"max_displacement_mm": 1.0, "moving_points": 3},
                  "b": {"max_displacement_mm": 2.0, "moving_points": 4, "checks": None},
                  "c": {"max_displacement_mm": float("nan"), "moving_points": 1, "checks": {
                      "eye_left": {"closure": 0.4, "source_closure": 1.0, "crossing_mm": None},
                      "eye_right": None, "status": "warning",
                      "warnings": ["lids stay 3 mm apart </script>"]}}}}}}
    html = render_page(page_data(report, {}))
    data = _page_json(html)
    shapes = data["targets"][0]["shapes"]
    assert [s["name"] for s in shapes] == ["a", "b", "c"]
    assert shapes[2]["max_displacement_mm"] is None  # NaN is not JSON
    assert shapes[2]["checks"]["warnings"] == ["lids stay 3 mm apart </script>"]
    assert html.count("</script>") == 2  # the data cannot close its script element


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def chromium(args, tmp_path, timeout=90):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--no-first-run", "--disable-quic", f"--user-data-dir={tmp_path / 'profile'}",
           "--enable-logging=stderr", "--v=0", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_page_runs_in_headless_chromium(run, tmp_path):
    report, out = run
    url = (out / "review" / "index.html").resolve().as_uri()
    r = chromium(["--virtual-time-budget=5000", "--dump-dom", url], tmp_path)
    dom = r.stdout
    assert 'data-ready="1"' in dom, r.stderr[-2000:]  # the script ran to its end
    assert dom.count('class="card') == len(SHAPES)
    errors = [ln for ln in r.stderr.splitlines()
              if "CONSOLE" in ln and ("Uncaught" in ln or "Error" in ln)]
    assert not errors, errors
    shot = tmp_path / "page.png"
    r = chromium(["--window-size=1280,1600", "--hide-scrollbars", "--virtual-time-budget=5000",
                  f"--screenshot={shot}", url], tmp_path)
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1600, 1280)
    assert np.ptp(img.reshape(-1, 3), axis=0).max() > 100  # not a blank page


def test_refused_face_gets_an_image_and_a_page(tmp_path):
    from pxr import Usd

    from facedt_usd.errors import LandmarkError

    shot = make_shot(tmp_path)
    stage = Usd.Stage.Open(str(shot))
    stage.GetPrimAtPath("/World/Tgt/Face").RemoveProperty("primvars:facedt:landmarks")
    stage.GetRootLayer().Save()
    out = tmp_path / "out"
    with pytest.raises(LandmarkError) as err:
        api.process(str(shot), str(out))
    assert err.value.exit_code == 6
    failed = out / "review" / "Face_failed.png"
    import cv2

    img = cv2.imread(str(failed))
    assert img is not None and img.shape[0] > 256
    data = json.loads((out / "report.json").read_text())
    assert data["outputs"]["review_failed_png"] == "review/Face_failed.png"
    html = (out / "review" / "index.html").read_text(encoding="utf-8")
    assert "LandmarkError" in html and "Face_failed.png" in html


def test_page_shows_the_seal_pairs_of_a_target():
    seal = {"opening": "jawOpen", "closing": "mouthClose", "mode": "rest",
            "gap_change_mm": 0.0005, "crossing_mm": 0.0, "source_gap_change_mm": -0.95,
            "source_crossing_mm": 1.13, "status": "ok", "warnings": []}
    report = {"command": "process", "inputs": {"stage": "s.usda", "targets": ["/T"]},
              "exit_code": 0, "faces": {}, "findings": [],
              "targets": {"/T": {"source": "/S", "shapes": {}, "seals": [
                  seal, {"opening": "a", "closing": "b", "status": "warning"}]}}}
    closed = {**seal, "mode": "closed", "gap_change_mm": -2.9, "gap_mm": 0.41,
              "closed_gap_mm": 0.44, "rest_gap_mm": 3.31}
    report["targets"]["/U"] = {"source": "/S", "shapes": {}, "seals": [closed]}
    html = render_page(page_data(report, {}))
    assert ("seal jawOpen + mouthClose (rest): lips 0.00 mm from rest, crossing 0.00 mm "
            "(source -0.95 mm, 1.13 mm), ok") in html
    assert "seal a + b (-): lips - from rest, crossing - (source -, -), warning" in html
    # lips apart at rest, closed by the seal: the gap left, the one asked for, the rest gap
    assert ("seal jawOpen + mouthClose (closed): lips -2.90 mm from rest, 0.41 mm apart "
            "(closed lips 0.44 mm, rest 3.31 mm), crossing 0.00 mm") in html


def test_page_says_how_each_piece_moves():
    pieces = [{"piece": "skin", "prim": "/T", "rule": "transfer", "matched_by": None},
              {"piece": "component@0", "prim": "/T/TeethUpper", "rule": "rigid",
               "matched_by": "group", "source_group": ["component@1"] * 16},
              {"piece": "component@9", "prim": "/T/Lashes", "rule": "follow_skin",
               "matched_by": "hair"},
              {"piece": "component@20", "prim": "/T/Head", "rule": "rigid",
               "matched_by": "inside"},
              {"piece": "component@40", "prim": "/T/Head", "rule": "rigid",
               "matched_by": "inside"}]
    report = {"command": "process", "inputs": {"stage": "s.usda", "targets": ["/T"]},
              "exit_code": 0, "faces": {}, "findings": [],
              "targets": {"/T": {"source": "/S", "shapes": {}, "pieces": pieces}}}
    html = render_page(page_data(report, {}))
    assert ("pieces skin: transfer, TeethUpper: rigid (group of 16), Lashes: follow_skin "
            "(hair), Head: rigid (inside) \u00d72") in html
