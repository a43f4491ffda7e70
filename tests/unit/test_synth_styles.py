"""Stylized training scenes (facedt_train.synth kinds anime / toon) and the stylized test
characters (examples/stylized/make_stylized.py): deterministic, ground truth carried."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ict(shared):
    from facedt_train.synth import ICTModel

    return ICTModel(shared / "ict-facekit" / "ict_facekit.npz")


@pytest.mark.slow
def test_stylized_kinds_are_deterministic_and_their_truth_lies_on_the_face(ict):
    from facedt_train.synth import TRAIN_STREAM, make_scene

    for i, kind in enumerate(("anime", "toon", "anime", "toon")):
        a = make_scene(ict, TRAIN_STREAM, 5000 + i, resolution=160, kind=kind, yaw=0.0)
        b = make_scene(ict, TRAIN_STREAM, 5000 + i, resolution=160, kind=kind, yaw=0.0)
        assert a.kind == kind
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(a.truth, b.truth)
        # every landmark of a near-frontal head falls on the rendered head
        r, c = np.round(a.truth[:, 1]).astype(int), np.round(a.truth[:, 0]).astype(int)
        assert a.valid[r, c].all(), kind
        # left and right as in iBUG: the subject's right eye (36-41) is on the image's left
        assert a.truth[36:42, 0].mean() < a.truth[42:48, 0].mean()


@pytest.mark.slow
def test_a_stylized_share_leaves_the_other_scenes_bitwise_as_they_were(ict):
    from facedt_train.synth import STYLE_KINDS, TRAIN_STREAM, make_scene

    kinds = []
    for i in range(12):
        s = make_scene(ict, TRAIN_STREAM, i, resolution=96, stylized=0.3)
        kinds.append(s.kind)
        if s.kind in STYLE_KINDS:
            continue
        old = make_scene(ict, TRAIN_STREAM, i, resolution=96)
        assert old.kind == s.kind
        np.testing.assert_array_equal(old.image, s.image)
        np.testing.assert_array_equal(old.truth, s.truth)
    assert any(k in STYLE_KINDS for k in kinds) and not all(k in STYLE_KINDS for k in kinds)


def test_stylized_share_is_drawn_at_its_rate():
    from facedt_train.synth import TRAIN_STREAM

    hits = [np.random.default_rng([TRAIN_STREAM, i, 1]).random() < 0.25 for i in range(2000)]
    assert 0.22 < np.mean(hits) < 0.28


@pytest.mark.slow
def test_warps_carry_the_landmarks_and_change_the_proportions(ict):
    from facedt_train.stylize import warp_proportions

    lm = ict.landmarks
    p0 = ict.neutral
    for kind in ("anime", "toon"):
        p, st = warp_proportions(p0, lm, np.random.default_rng(3), kind)
        assert p.shape == p0.shape

        def width(q, a, b):
            return np.linalg.norm(q[lm[a]] - q[lm[b]])

        # each eye widened about its centre by the drawn factor (smooth fall-off: ~within 15 %)
        for a, b in ((36, 39), (42, 45)):
            assert abs(width(p, a, b) / width(p0, a, b) / st["eye_x"] - 1) < 0.15
        assert abs(width(p, 48, 54) / width(p0, 48, 54) / st["mouth"] - 1) < 0.15
        # the nose is narrower and its tip comes back towards its base
        assert width(p, 31, 35) < 0.95 * width(p0, 31, 35)
        depth0 = p0[lm[30], 2] - p0[lm[[39, 42]], 2].mean()
        depth = p[lm[30], 2] - p[lm[[39, 42]], 2].mean()
        assert depth < 0.95 * depth0
        # far from the face (the back of the head, the shoulders) nothing moves
        back = p0[:, 2] < -5.0
        assert np.abs(p[back & (p0[:, 1] < 0)] - p0[back & (p0[:, 1] < 0)]).max() < 1e-9


@pytest.mark.slow
def test_stylized_characters_are_written_with_their_truth(shared, tmp_path):
    sys.path.insert(0, str(ROOT / "examples" / "stylized"))
    import make_stylized
    from pxr import Usd, UsdGeom

    for name in ("anime-mh", "animal-mh"):
        path = make_stylized.write(tmp_path, name)
        again = make_stylized.write(tmp_path / "again", name)
        assert path.read_bytes() == again.read_bytes()  # deterministic
        truth = json.loads((tmp_path / f"{name}.truth.json").read_text())
        shot = Usd.Stage.Open(str(tmp_path / f"{name}.shot.usda"))
        assert shot.GetPrimAtPath("/Shot/Target/Skin").IsA(UsdGeom.Mesh)
        stage = Usd.Stage.Open(str(path))
        meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
        assert str(meshes[0].GetPath()) == "/Face/Skin" and len(meshes) >= 5
        skin = UsdGeom.Mesh(meshes[0])
        pts = np.asarray(skin.GetPointsAttr().Get(), np.float64)
        tris = np.asarray(skin.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
        for k in ("eye_right", "eye_left", "mouth"):
            ids = np.asarray(truth[k])
            assert len(ids) >= 6 and ids.max() < len(pts)
        er = pts[truth["eye_right"]].mean(0)
        el = pts[truth["eye_left"]].mean(0)
        assert er[0] < el[0]  # the subject's right eye at -X (face towards +Z)
        eye = np.linalg.norm(er - el)
        loops = make_stylized.boundary_loops(tris)
        holes = [c for c in (er, el) if make_stylized.nearest_loop(loops, pts, c, eye) is not None]
        assert not holes  # MakeHuman's skin has no eye holes (the animal's mouth is closed too)
        if name.startswith("animal"):
            mouth = pts[truth["mouth"]].mean(0)
            assert make_stylized.nearest_loop(loops, pts, mouth, eye) is None
        # the eye parts are separate meshes in front of the skin at the eye centre
        near = np.linalg.norm(pts[:, :2] - er[:2], axis=1) < 0.1 * eye
        front = max(np.asarray(UsdGeom.Mesh(m).GetPointsAttr().Get())[:, 2].max()
                    for m in meshes[1:] if m.GetName().startswith(("Eye", "Highlight")))
        assert front > pts[near, 2].max()
