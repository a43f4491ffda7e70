"""Raw-scan training scenes (facedt_train.synth kind ``scan``): one sheet of what a scanner
sees, cracked where the surface turns away, posed as any scene; deterministic, truth carried,
and added after the other training scenes, which stay as they were."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def ict(shared):
    from facedt_train.synth import ICTModel

    return ICTModel(shared / "ict-facekit" / "ict_facekit.npz")


def _holes(scene) -> float:
    """Share of empty pixels inside the outline of the jaw and brow points."""
    import cv2

    hull = cv2.convexHull(np.round(scene.truth[:27]).astype(np.int32))
    inside = np.zeros(scene.valid.shape, np.uint8)
    cv2.fillConvexPoly(inside, hull, 1)
    return float((~scene.valid & (inside > 0)).sum() / max(int(inside.sum()), 1))


@pytest.mark.slow
def test_scan_scenes_are_one_cracked_sheet_with_their_truth_on_it(ict):
    from facedt_train.synth import SCAN_KIND, TRAIN_STREAM, make_scene

    for i in range(3):
        a = make_scene(ict, TRAIN_STREAM, 7000 + i, resolution=160, kind=SCAN_KIND, yaw=0.0)
        b = make_scene(ict, TRAIN_STREAM, 7000 + i, resolution=160, kind=SCAN_KIND, yaw=0.0)
        assert a.kind == SCAN_KIND
        np.testing.assert_array_equal(a.image, b.image)
        full = make_scene(ict, TRAIN_STREAM, 7000 + i, resolution=160, kind="default", yaw=0.0)
        # the same head in the same pose (the sheet is framed on itself: up to scale and shift)
        def unit(t):
            t = t - t.mean(axis=0)
            return t / np.linalg.norm(t)

        np.testing.assert_allclose(unit(a.truth), unit(full.truth), atol=1e-9)
        # cracks open inside the face (the whole head shows none there)
        assert _holes(a) > 2 * _holes(full) and _holes(a) > 0.002
        r, c = np.round(a.truth[27:36, 1]).astype(int), np.round(a.truth[27:36, 0]).astype(int)
        assert a.valid[r, c].mean() > 0.5  # the nose is on the sheet


@pytest.mark.slow
def test_scan_scenes_are_added_after_the_training_scenes(shared):
    from facedt_train.synth import SCAN_FIRST, SCAN_KIND, TRAIN_STREAM, ICTModel, make_scene
    from facedt_train.train import render_scenes

    data = str(shared / "ict-facekit" / "ict_facekit.npz")
    plain = render_scenes(data, renders=2, resolution=64)
    more = render_scenes(data, renders=2, resolution=64, scans=1)
    assert len(more[0]) == len(plain[0]) + 2  # one more scene, and its mirror
    for a, b in zip(plain[0], more[0]):  # the scenes before it are untouched
        np.testing.assert_array_equal(a, b)
    scan = make_scene(ICTModel(data), TRAIN_STREAM, SCAN_FIRST, resolution=64, kind=SCAN_KIND)
    np.testing.assert_array_equal(more[0][4], scan.image)
