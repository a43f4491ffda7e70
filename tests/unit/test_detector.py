"""Tests of the landmark detector API, the SDM descriptors, training and the shipped model."""

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from facedt_train.ridge import ridge
from facedt_train.train import fit_fine_stages
from facedt_usd.errors import LandmarkError, UsageError
from facedt_usd.landmarks import Detection, available_detectors, get_detector, register_detector
from facedt_usd.landmarks.features import grid_descriptor, local_descriptors, orientation_integrals
from facedt_usd.landmarks.ibug import MIRROR, mirror_points
from facedt_usd.landmarks.sdm import DEFAULT_MODEL, SDMModel, nme, similarity

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("FACEDT_SHARED_DATA", ROOT / ".." / "shared" / "data"))
ICT = DATA / "ict-facekit" / "ict_facekit.npz"


def test_mirror_permutation_is_an_involution():
    assert sorted(MIRROR) == list(range(68))
    np.testing.assert_array_equal(MIRROR[MIRROR], np.arange(68))
    assert MIRROR[36] == 45 and MIRROR[48] == 54 and MIRROR[30] == 30
    assert not MIRROR.flags.writeable
    p = np.random.default_rng(1).random((68, 2)) * 100
    np.testing.assert_allclose(mirror_points(mirror_points(p, 120), 120), p)


def test_orientation_integrals_and_descriptors():
    rng = np.random.default_rng(0)
    img = (rng.random((60, 80)) * 255).astype(np.uint8)
    integ = orientation_integrals(img)
    assert integ.shape == (8, 61, 81)
    assert (integ[:, 0, :] == 0).all() and (integ[:, :, 0] == 0).all()
    pts = np.array([[10.0, 10.0], [40.0, 30.0], [79.0, 59.0], [-20.0, 5.0]])
    d = local_descriptors(integ, pts, patch=16)
    assert d.shape == (4 * 128,) and d.dtype == np.float32
    np.testing.assert_array_equal(d, local_descriptors(orientation_integrals(img), pts, 16))
    blocks = d.reshape(4, 128)
    np.testing.assert_allclose(np.linalg.norm(blocks[:3], axis=1), 1.0, atol=1e-5)
    assert np.all(blocks[3] == 0)  # entirely outside the image
    # a vertical edge puts its energy into the horizontal-gradient bins
    edge = np.zeros((64, 64), np.uint8)
    edge[:, 32:] = 200
    h = local_descriptors(orientation_integrals(edge), np.array([[32.0, 32.0]]), 16, cells=1)
    assert h.argmax() == 0
    g = grid_descriptor(np.zeros((64, 64), np.uint8))
    assert g.shape == (8 * 8 * 8 + 16 * 16,) and np.isfinite(g).all()


def test_similarity_recovers_transform():
    rng = np.random.default_rng(2)
    src = rng.random((68, 2)) * 50
    a, s, t = 0.3, 1.7, np.array([5.0, -3.0])
    r = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    m = similarity(src, src @ r.T + t)
    np.testing.assert_allclose(m[:, :2], r, atol=1e-9)
    np.testing.assert_allclose(m[:, 2], t, atol=1e-9)


def test_ridge_recovers_a_linear_map():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, 30)).astype(np.float32)
    W = rng.normal(size=(30, 4))
    Y = X @ W + 2.0
    st = ridge(X, Y, factor=1e-6)
    np.testing.assert_allclose(st(X), Y, atol=1e-2)
    st2 = ridge(X[:20], Y[:20], factor=1e-6)  # dual branch (N < D)
    np.testing.assert_allclose(st2(X[:20]), Y[:20], atol=1e-2)


def test_ridge_picks_the_factor_by_validation():
    rng = np.random.default_rng(6)
    X = rng.normal(size=(300, 40)).astype(np.float32)
    W = rng.normal(size=(40, 2))
    val = np.arange(300) % 5 == 0
    clean = X @ W
    st = ridge(X, clean, [10.0, 1e-6], val=val)  # noiseless: the tiny factor must win
    np.testing.assert_allclose(st(X), clean, atol=1e-2)
    noise = rng.normal(size=(300, 2)) * 50.0  # pure noise: the large factor must win
    st = ridge(X, noise, [1e-6, 100.0], val=val)
    assert np.abs(st(X) - noise.mean(0)).max() < 0.5 * np.abs(noise - noise.mean(0)).max()
    assert np.linalg.norm(st.C @ st.B) < 0.1 * np.linalg.norm(ridge(X, noise, 1e-6).C)


def test_dual_ridge_picks_the_factor_by_validation():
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


def _synthetic(rng, base, n):
    """Cartoon faces: the 68-point shape drawn as polylines under a random similarity."""
    images, truths = [], []
    groups = [range(0, 17), range(17, 22), range(22, 27), range(27, 31), range(31, 36),
              range(36, 42), range(42, 48), range(48, 60), range(60, 68)]
    for _ in range(n):
        a = np.radians(rng.normal(0, 8))
        s = rng.uniform(0.8, 1.2)
        r = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        c = base.mean(0)
        t = (base - c) @ r.T + c + rng.normal(0, 4, 2) + rng.normal(0, 0.8, base.shape)
        img = np.zeros((128, 128), np.uint8)
        for g in groups:
            cv2.polylines(img, [np.round(t[list(g)] * 4).astype(np.int32)], len(g) > 5 and
                          g.start >= 36, 200, 2, cv2.LINE_AA, shift=2)
        images.append(img)
        truths.append(t)
    return images, truths


@pytest.fixture(scope="module")
def mean68():
    ang = np.linspace(0, 2 * np.pi, 68, endpoint=False)
    rng = np.random.default_rng(4)
    return np.stack([64 + 36 * np.cos(ang), 64 + 40 * np.sin(ang)], 1) + rng.normal(0, 6, (68, 2))


def test_tiny_sdm_converges_on_synthetic_shapes(mean68):
    rng = np.random.default_rng(5)
    images, truths = _synthetic(rng, mean68, 160)
    starts = np.array([mean68 + rng.normal(0, 3, 2) for _ in images])
    owners = np.arange(len(images))
    stages, out = fit_fine_stages(images, truths, owners, starts, mean68, [24.0, 16.0, 12.0],
                                  ridge_factor=0.05)
    before = np.mean([nme(s, t) for s, t in zip(starts, truths)])
    train_after = np.mean([nme(s, t) for s, t in zip(out, truths)])
    assert train_after < 0.5 * before
    # held-out synthetic images
    model = SDMModel(mean_shape=mean68, coarse=[], fine=stages, patches=[24.0, 16.0, 12.0],
                     classifier=None, hypotheses=np.zeros((1, 3)))
    # the forked workers give the same stages, bit for bit
    stages2, out2 = fit_fine_stages(images, truths, owners, starts, mean68, [24.0, 16.0, 12.0],
                                    ridge_factor=0.05, workers=2)
    np.testing.assert_array_equal(out, out2)
    np.testing.assert_array_equal(stages[-1].C, stages2[-1].C)
    ti, tt = _synthetic(rng, mean68, 20)
    ts = [mean68 + rng.normal(0, 3, 2) for _ in ti]
    e0 = np.mean([nme(s, t) for s, t in zip(ts, tt)])
    e1 = np.mean([nme(model.run_fine(i, s), t) for i, s, t in zip(ti, ts, tt)])
    assert e1 < 0.7 * e0


def test_registry_errors_and_custom_detector():
    assert "sdm" in available_detectors()
    with pytest.raises(UsageError, match="available: .*sdm"):
        get_detector("no-such-detector")

    class Fixed:
        name = "fixed"

        def __init__(self, model):
            self.model = model

        def detect(self, image, valid):
            return Detection(points=np.zeros((68, 2)), confidence=1.0, details={})

    register_detector("fixed-test", Fixed)
    det = get_detector("fixed-test", "m.bin")
    assert det.model == "m.bin" and "fixed-test" in available_detectors()
    with pytest.raises(UsageError):
        register_detector("", Fixed)
    with pytest.raises(UsageError, match="model file"):
        get_detector("sdm", "/nonexistent/model.npz")
    if "lbf" in available_detectors():
        with pytest.raises(UsageError, match="lbfmodel"):
            get_detector("lbf")


@pytest.fixture(scope="module")
def sdm():
    assert DEFAULT_MODEL.is_file(), "the shipped model is missing: run facedt_train.train"
    return get_detector("sdm")


def test_shipped_model_metadata(sdm):
    cfg = sdm.model.config
    assert cfg["format_version"] == 1 and cfg["renders"] > 0
    assert len(sdm.model.fine) == len(sdm.model.patches) >= 3
    assert DEFAULT_MODEL.stat().st_size < 20e6


def test_model_save_load_roundtrip(sdm, tmp_path):
    path = tmp_path / "m.npz"
    sdm.model.save(path)
    back = SDMModel.load(path)
    assert back.frame == sdm.model.frame and back.patches == sdm.model.patches
    np.testing.assert_allclose(back.mean_shape, sdm.model.mean_shape)
    # the mean shape fits inside the stored frame
    assert 0 < back.mean_shape.min() and back.mean_shape.max() < back.frame
    np.testing.assert_array_equal(back.fine[-1].C, sdm.model.fine[-1].C)
    # loading and saving the shipped model gives its bytes back (nothing is lost or added)
    assert path.read_bytes() == DEFAULT_MODEL.read_bytes()


def test_models_of_removed_layouts_are_refused_with_a_retrain_hint(sdm, tmp_path):
    with np.load(DEFAULT_MODEL) as z:
        arrays = {k: z[k] for k in z.files}
    for name, edit in (("noframe", lambda a: a.pop("frame")),
                       ("side", lambda a: a.update(side_n=np.array(0)))):
        a = dict(arrays)
        edit(a)
        np.savez(tmp_path / f"{name}.npz", **a)
        with pytest.raises(UsageError, match="retrain with `python -m facedt_train.train`"):
            SDMModel.load(tmp_path / f"{name}.npz")


def test_detector_rejects_empty_and_mismatched_input(sdm):
    with pytest.raises(LandmarkError):
        sdm.detect(np.zeros((64, 64), np.uint8), np.zeros((64, 64), bool))
    with pytest.raises(LandmarkError):
        sdm.detect(np.zeros((64, 64), np.uint8), np.ones((32, 64), bool))


@pytest.mark.slow
def test_shipped_model_on_heldout_ict_render(sdm):
    if not ICT.is_file():
        pytest.skip("shared ICT data absent")
    from facedt_train.synth import HELDOUT_STREAM, ICTModel, make_scene
    from facedt_usd.raster import render

    ict = ICTModel(ICT)
    errs, confs = [], []
    for i, yaw in enumerate((0.0, 18.0)):
        s = make_scene(ict, HELDOUT_STREAM, 50 + i, resolution=384, kind="default", yaw=yaw)
        d = sdm.detect(s.image, s.valid)
        assert d.points.shape == (68, 2) and 0.0 <= d.confidence <= 1.0
        errs.append(nme(d.points, s.truth))
        confs.append(d.confidence)
    assert max(errs) < 0.06, errs
    # a sphere is not a face
    u, v = np.meshgrid(np.linspace(0, np.pi, 30), np.linspace(0, 2 * np.pi, 60, endpoint=False))
    p = np.stack([np.sin(u) * np.cos(v), np.cos(u), np.sin(u) * np.sin(v)], -1).reshape(-1, 3)
    iu, iv = np.meshgrid(np.arange(29), np.arange(60))
    a = (iv * 30 + iu).ravel()
    b = (((iv + 1) % 60) * 30 + iu).ravel()
    tris = np.concatenate([np.stack([a, a + 1, b + 1], 1), np.stack([a, b + 1, b], 1)])
    r = render(p, tris, resolution=384, cull_backfaces=False)
    assert sdm.detect(r.image, r.valid).confidence < min(confs)
