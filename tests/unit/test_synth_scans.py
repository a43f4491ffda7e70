"""Raw-scan training scenes (facedt_train.synth kind ``scan``): one sheet of what a scanner
sees, cracked where the surface turns away, posed as any scene; deterministic, truth carried,
and a scan share leaves the other scenes bitwise as they were."""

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
def test_a_scan_share_leaves_the_other_scenes_bitwise_as_they_were(ict):
    from facedt_train.synth import SCAN_KIND, TRAIN_STREAM, make_scene

    kinds = []
    for i in range(12):
        s = make_scene(ict, TRAIN_STREAM, i, resolution=96, scans=0.3)
        kinds.append(s.kind)
        if s.kind == SCAN_KIND:
            continue
        old = make_scene(ict, TRAIN_STREAM, i, resolution=96)
        np.testing.assert_array_equal(s.image, old.image)
        np.testing.assert_array_equal(s.truth, old.truth)
    assert SCAN_KIND in kinds and len(set(kinds)) > 1
