"""Pose-selected late stages of the SDM cascade (sdm.SDMModel.side / pose, train.fit_pose)."""

import numpy as np
import pytest

from facedt_usd.landmarks import mirror_points
from facedt_usd.landmarks.sdm import LinearStage, SDMModel, pose_features, similarity
from facedt_usd.landmarks.train import fit_pose

D = 68 * 128


@pytest.fixture(scope="module")
def mean68():
    ang = np.linspace(0, 2 * np.pi, 68, endpoint=False)
    rng = np.random.default_rng(4)
    return np.stack([64 + 36 * np.cos(ang), 64 + 40 * np.sin(ang)], 1) + rng.normal(0, 6, (68, 2))


def _const(offset, dim=D):
    """A stage that ignores its descriptor and moves every point by ``offset`` (2,)."""
    return LinearStage(np.zeros(dim, np.float32), np.zeros((dim, 1), np.float32),
                       np.zeros((1, 136), np.float32),
                       np.tile(np.asarray(offset, np.float32), 68))


def _pose(yaw):
    return LinearStage(np.zeros(136, np.float32), np.zeros((136, 1), np.float32),
                       np.zeros((1, 1), np.float32), np.array([yaw], np.float32))


def _model(mean68, yaw):
    return SDMModel(mean_shape=mean68, coarse=[], fine=[_const([0.0, 0.0]), _const([0.0, 1.0])],
                    patches=[16.0, 12.0], classifier=_const([0.0, 0.0]),
                    hypotheses=np.zeros((1, 3)), frame=128, side=[_const([2.0, 0.0])],
                    pose=_pose(yaw), pose_bin=10.0)


def test_pose_features_ignore_similarity(mean68):
    a = 0.4
    r = 1.6 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    s = mean68 + np.random.default_rng(1).normal(0, 2, mean68.shape)
    np.testing.assert_allclose(pose_features(s @ r.T + [30.0, -7.0], mean68),
                               pose_features(s, mean68), atol=1e-9)
    np.testing.assert_allclose(pose_features(mean68, mean68), 0.0, atol=1e-9)


def test_branch_selection_and_mirroring(mean68):
    img = np.zeros((128, 128), np.uint8)
    shape = mean68.copy()  # similarity = identity: frame offsets are image offsets
    assert np.allclose(similarity(shape, mean68)[:, :2], np.eye(2))
    centre = _model(mean68, 3.0)
    assert centre.split == 1 and centre.pose_branch(shape) == (False, False)
    np.testing.assert_allclose(centre.run_fine(img, shape) - shape, [[0.0, 1.0]] * 68, atol=1e-6)
    right = _model(mean68, 25.0)
    assert right.pose_branch(shape) == (True, False)
    np.testing.assert_allclose(right.run_fine(img, shape) - shape, [[2.0, 0.0]] * 68, atol=1e-6)
    # turned the other way: the side stage runs on the mirrored image, its move is mirrored back
    left = _model(mean68, -25.0)
    assert left.pose_branch(shape) == (True, True)
    moved = left.run_fine(img, shape)
    flipped = mirror_points(shape, 128)
    m = similarity(flipped, mean68)
    step = (flipped @ m[:, :2].T + m[:, 2] + [2.0, 0.0] - m[:, 2]) @ np.linalg.inv(m[:, :2]).T
    expect = mirror_points(step, 128)
    np.testing.assert_allclose(moved, expect, atol=1e-6)
    assert (moved - shape)[:, 0].mean() < -1.0  # a move to the right, seen in a mirror
    # stopping before the split never consults the pose
    np.testing.assert_allclose(left.run_fine(img, shape, 0, 1), shape, atol=1e-6)


def test_side_stages_survive_save_load(mean68, tmp_path):
    m = _model(mean68, -12.5)
    m.pose_bin = 7.5
    m.save(tmp_path / "m.npz")
    back = SDMModel.load(tmp_path / "m.npz")
    assert back.split == 1 and len(back.side) == 1 and back.pose_bin == 7.5
    assert back.yaw(mean68) == pytest.approx(-12.5)
    np.testing.assert_array_equal(back.side[0].b, m.side[0].b)
    # a model without side stages loads without a pose branch
    plain = SDMModel(mean_shape=mean68, coarse=[], fine=m.fine, patches=m.patches,
                     classifier=m.classifier, hypotheses=m.hypotheses, frame=128)
    plain.save(tmp_path / "p.npz")
    back = SDMModel.load(tmp_path / "p.npz")
    assert back.side == [] and back.pose is None and back.split == 2


def test_fit_pose_recovers_a_linear_yaw(mean68):
    rng = np.random.default_rng(7)
    # a "yaw" that moves the points along a fixed deformation, plus shape noise
    mode = rng.normal(0, 1, mean68.shape)
    mode -= mode.mean(0)
    yaws = rng.uniform(-30, 30, 400)
    shapes = np.array([mean68 + y * 0.1 * mode + rng.normal(0, 0.05, mean68.shape)
                       for y in yaws])
    st = fit_pose(shapes, yaws, mean68, val=np.arange(400) % 10 == 0)
    est = np.array([st(pose_features(s, mean68))[0] for s in shapes])
    assert np.abs(est - yaws).mean() < 1.0


def test_dual_ridge_picks_the_factor_by_validation():
    from facedt_usd.landmarks.train import ridge

    rng = np.random.default_rng(8)
    X = rng.normal(size=(60, 200)).astype(np.float32)  # N < D: the kernel (dual) system
    val = np.arange(60) % 4 == 0
    W = rng.normal(size=(200, 2))
    clean = X @ W
    st = ridge(X, clean, [100.0, 1e-6], val=val)  # noiseless: the tiny factor must win
    assert np.abs(st(X) - clean).max() < 1e-2 * np.abs(clean).max()
    noise = rng.normal(size=(60, 2)) * 50.0  # pure noise: the large factor must win
    st = ridge(X, noise, [1e-6, 100.0], val=val)
    assert np.linalg.norm(st.C @ st.B) < 0.1 * np.linalg.norm(ridge(X, noise, 1e-6).C)


def test_shipped_model_estimates_the_yaw():
    """The shipped model's yaw estimator on held-out renders (skips without the shared data)."""
    import os
    from pathlib import Path

    from facedt_usd.landmarks.sdm import DEFAULT_MODEL

    root = Path(__file__).resolve().parents[2]
    ict_path = Path(os.environ.get("FACEDT_SHARED_DATA", root / ".." / "shared" / "data"))
    ict_path = ict_path / "ict-facekit" / "ict_facekit.npz"
    if not ict_path.is_file():
        pytest.skip("shared ICT data absent")
    model = SDMModel.load(DEFAULT_MODEL)
    if not model.side:
        pytest.skip("the shipped model has no pose-selected stages")
    from facedt_usd.landmarks.synth import HELDOUT_STREAM, ICTModel, make_scene

    ict = ICTModel(ict_path)
    est = []
    for i, yaw in enumerate((0.0, 24.0, -24.0)):
        s = make_scene(ict, HELDOUT_STREAM, 50 + i, resolution=288, kind="default", yaw=yaw)
        est.append(model.yaw(s.truth))
    assert abs(est[0]) < model.pose_bin, est
    assert est[1] > model.pose_bin and est[2] < -model.pose_bin, est
