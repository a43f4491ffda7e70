"""Region stages after the SDM cascade (landmarks.regions, facedt_train.train_regions helpers)."""

import numpy as np
import pytest

from facedt_train.train_regions import REGION_DEFS, frame_size, jitter
from facedt_usd.config import LandmarkConfig
from facedt_usd.landmarks.ibug import MIRROR, mirror_points
from facedt_usd.landmarks.regions import Region, refine_regions, region_frame
from facedt_usd.landmarks.sdm import LinearStage, SDMModel
from facedt_usd.landmarks.warp import apply_affine


@pytest.fixture(scope="module")
def face():
    """An upright 68-point shape: (mean shape in a 160 frame, the same face in a 400 px image)."""
    rng = np.random.default_rng(3)
    mean = np.stack([np.linspace(30, 130, 68), 80 + 30 * np.sin(np.linspace(0, 6, 68))], 1)
    mean = mean + rng.normal(0, 3, mean.shape)
    # make the shape left/right consistent with the iBUG permutation (x mirrored about 80)
    mirrored = mean.copy()
    mirrored[:, 0] = 159 - mirrored[:, 0]
    mean = 0.5 * (mean + mirrored[MIRROR])
    shape = mean * 1.7 + [40.0, 25.0]  # image = 1.7 x frame, no rotation
    return mean, shape


def _const_region(name, offset, size=96):
    idx, paired, scale, _ = REGION_DEFS[name]
    k = len(idx)
    d = k * 128
    st = LinearStage(np.zeros(d, np.float32), np.zeros((d, 1), np.float32),
                     np.zeros((1, 2 * k), np.float32), np.tile(np.float32(offset), k))
    return Region(name=name, idx=np.asarray(idx), scale=scale, size=size, paired=paired,
                  patches=[12.0], stages=[st])


def test_frame_centres_the_region_at_its_scale(face):
    mean, shape = face
    idx, _, scale, _ = REGION_DEFS["eye"]
    m = region_frame(shape, mean, idx, scale, 96)
    local = apply_affine(m, shape[list(idx)])
    np.testing.assert_allclose(local.mean(axis=0), [47.5, 47.5], atol=1e-9)
    # image -> frame scale: (1 / 1.7) face similarity x region magnification
    np.testing.assert_allclose(np.sqrt(abs(np.linalg.det(m[:, :2]))), scale / 1.7, rtol=1e-9)


def test_paired_region_moves_the_left_side_through_the_mirror(face):
    mean, shape = face
    img = np.zeros((400, 400), np.uint8)
    eye = _const_region("eye", [1.0, 0.5])
    out = refine_regions([eye], img, shape, mean)
    k = 1.7 / eye.scale  # frame px -> image px
    right, left = list(range(36, 42)), list(range(42, 48))
    np.testing.assert_allclose(out[right] - shape[right], [[k, 0.5 * k]] * 6, atol=1e-6)
    # the left eye was refined on the mirrored image: its x move is mirrored back
    np.testing.assert_allclose(out[left] - shape[left], [[-k, 0.5 * k]] * 6, atol=1e-6)
    others = [i for i in range(68) if i not in right + left]
    np.testing.assert_array_equal(out[others], shape[others])


def test_self_symmetric_region_averages_the_mirror_pass(face):
    mean, shape = face
    img = np.zeros((400, 400), np.uint8)
    mouth = _const_region("mouth", [2.0, 1.0], size=128)
    out = refine_regions([mouth], img, shape, mean)
    k = 1.7 / mouth.scale
    idx = list(range(48, 68))
    # x moves cancel (image and mirror disagree), y moves agree
    np.testing.assert_allclose(out[idx] - shape[idx], [[0.0, k]] * 20, atol=1e-6)


def test_regions_round_trip_through_the_model_file(face, tmp_path):
    mean, _ = face
    zero = LinearStage(np.zeros(8, np.float32), np.zeros((8, 1), np.float32),
                       np.zeros((1, 136), np.float32), np.zeros(136, np.float32))
    regions = [_const_region("eye", [1.0, 0.0]), _const_region("mouth", [0.0, 2.0], size=80)]
    model = SDMModel(mean_shape=mean, coarse=[], fine=[zero], patches=[16.0], classifier=zero,
                     hypotheses=np.zeros((1, 3)), regions=regions)
    model.save(tmp_path / "m.npz")
    back = SDMModel.load(tmp_path / "m.npz")
    assert [r.name for r in back.regions] == ["eye", "mouth"]
    for a, b in zip(regions, back.regions):
        assert (a.scale, a.size, a.paired, a.patches) == (b.scale, b.size, b.paired, b.patches)
        np.testing.assert_array_equal(a.idx, b.idx)
        np.testing.assert_array_equal(a.stages[0].b, b.stages[0].b)
    assert SDMModel.load(tmp_path / "m.npz").regions[1].paired is False


def test_model_without_regions_saves_none(face, tmp_path):
    mean, _ = face
    zero = LinearStage(np.zeros(8, np.float32), np.zeros((8, 1), np.float32),
                       np.zeros((1, 136), np.float32), np.zeros(136, np.float32))
    SDMModel(mean_shape=mean, coarse=[], fine=[zero], patches=[16.0], classifier=zero,
             hypotheses=np.zeros((1, 3))).save(tmp_path / "plain.npz")
    with np.load(tmp_path / "plain.npz") as z:
        assert not any(k.startswith("reg") for k in z.files)
    assert SDMModel.load(tmp_path / "plain.npz").regions == []


def test_training_helpers(face):
    mean, shape = face
    idx = np.asarray(REGION_DEFS["eye"][0])
    size = frame_size(mean, idx, 2.0, 24.0)
    assert size % 2 == 0 and size >= 2 * 24 + np.ptp(mean[idx, 0]) * 2
    cfg = {"scale_sd": 0.04, "rot_sd": 3.0, "shift": 0.02, "point_sd": 0.01}
    a = jitter(shape[idx], 100.0, np.random.default_rng([1, 2]), cfg)
    b = jitter(shape[idx], 100.0, np.random.default_rng([1, 2]), cfg)
    np.testing.assert_array_equal(a, b)  # seeded
    assert 0 < np.abs(a - shape[idx]).max() < 20
    # mirrored truth of a mirrored image is the same face
    w = 400
    np.testing.assert_allclose(mirror_points(mirror_points(shape, w), w), shape)


def test_shipped_regions_sharpen_the_eyes_and_mouth_on_heldout_renders():
    """The shipped model's region stages must move eye and mouth points towards the truth."""
    import os
    from pathlib import Path

    from facedt_usd.landmarks.sdm import SDMDetector

    root = Path(__file__).resolve().parents[2]
    ict = Path(os.environ.get("FACEDT_SHARED_DATA", root / ".." / "shared" / "data")) / \
        "ict-facekit" / "ict_facekit.npz"
    if not ict.is_file():
        pytest.skip("shared ICT data absent")
    from facedt_train.synth import HELDOUT_STREAM, ICTModel, make_scene

    det = SDMDetector.load()
    plain_det = SDMDetector(det.model, use_regions=False)
    assert [r.name for r in det.model.regions] == ["eye", "mouth", "brow"]
    model = ICTModel(ict)
    before, after = [], []
    for i, yaw in enumerate((0.0, -12.0, 15.0)):
        s = make_scene(model, HELDOUT_STREAM, 60 + i, resolution=512, kind="default", yaw=yaw)
        plain = plain_det.detect(s.image, s.valid)
        refined = det.detect(s.image, s.valid)
        assert refined.details["regions"] == ["eye", "mouth", "brow"]
        assert refined.confidence == plain.confidence
        pts = list(range(36, 68))
        before.append(np.linalg.norm(plain.points[pts] - s.truth[pts], axis=1).mean())
        after.append(np.linalg.norm(refined.points[pts] - s.truth[pts], axis=1).mean())
        # the jaw and nose are not touched
        np.testing.assert_array_equal(refined.points[:17], plain.points[:17])
    assert np.mean(after) < 0.85 * np.mean(before), (before, after)


def test_a_region_moving_far_beyond_training_keeps_the_cascade_points(face):
    max_move = LandmarkConfig().region_max_move
    mean, shape = face
    img = np.zeros((400, 400), np.uint8)
    eye_dist = np.linalg.norm(shape[36] - shape[45])
    scale = REGION_DEFS["eye"][2]
    frame_px = scale / 1.7  # frame px per image px
    small = _const_region("eye", [0.5 * max_move * eye_dist * frame_px, 0.0])
    large = _const_region("eye", [2.0 * max_move * eye_dist * frame_px, 0.0])
    skipped = []
    out = refine_regions([small], img, shape, mean, skipped=skipped, max_move=max_move)
    assert skipped == [] and not np.allclose(out[36:48], shape[36:48])
    out = refine_regions([large], img, shape, mean, skipped=skipped, max_move=max_move)
    assert skipped == ["eye", "eye (left)"]
    np.testing.assert_array_equal(out, shape)
    # the limit is the config key: raised above the move, the large one is accepted
    skipped = []
    out = refine_regions([large], img, shape, mean, skipped=skipped, max_move=3 * max_move)
    assert skipped == [] and not np.allclose(out[36:48], shape[36:48])
