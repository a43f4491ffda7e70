"""Tests of the orthographic Z-buffer rasterizer."""

import numpy as np
import pytest

from facedt_usd.errors import MeshError
from facedt_usd.raster import render

QUAD = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
QUAD_TRIS = np.array([[0, 1, 2], [0, 2, 3]])


def test_quad_fills_window_and_ids():
    r = render(QUAD, QUAD_TRIS, resolution=16, margin=0.0)
    assert r.face_id.shape == (16, 16) and r.face_id.dtype == np.int32
    assert r.valid.all()
    # lower-right half (below the diagonal from (-1,-1) to (1,1)) is triangle 0
    assert r.face_id[15, 12] == 0 and r.face_id[0, 3] == 1
    assert r.scale == pytest.approx(8.0)
    np.testing.assert_allclose(r.project([[-1, 1, 0]]), [[-0.5, -0.5]])
    assert (r.image[r.valid] > 0).all()
    np.testing.assert_allclose(r.normal[r.valid], np.tile([0, 0, 1.0], (256, 1)), atol=1e-6)


def test_barycentrics_reproduce_pixel_centres():
    pts = np.array([[0.1, 0.2, 0.3], [0.9, 0.1, 0.5], [0.4, 0.8, 0.1]])
    tri = np.array([[0, 1, 2]])
    r = render(pts, tri, resolution=64, margin=0.1)
    rows, cols = np.nonzero(r.valid)
    assert len(rows) > 300
    b = r.bary[rows, cols].astype(np.float64)
    np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-5)
    xy = b @ pts[:, :2]
    centres = r.unproject(np.stack([cols, rows], axis=1))
    np.testing.assert_allclose(xy, centres, atol=1e-5)
    np.testing.assert_allclose(r.depth[rows, cols], b @ pts[:, 2], atol=1e-5)
    assert (r.depth[~r.valid] == 0).all() and (r.bary[~r.valid] == 0).all()


def test_occlusion_nearer_wins_in_any_order():
    far = QUAD.copy()
    near = QUAD * [0.5, 0.5, 1.0] + [0, 0, 1.0]
    pts = np.vstack([far, near])
    tris = np.vstack([QUAD_TRIS, QUAD_TRIS + 4])
    for order in (np.arange(4), np.array([2, 3, 0, 1])):
        r = render(pts, tris[order], resolution=32, margin=0.0)
        ids = order[r.face_id[16, 16]]
        assert ids in (2, 3)
        assert r.depth[16, 16] == pytest.approx(1.0)
        assert order[r.face_id[1, 1]] in (0, 1) and r.depth[1, 1] == pytest.approx(0.0)


def test_backface_culling():
    flipped = QUAD_TRIS[:, ::-1]
    assert not render(QUAD, flipped, resolution=8).valid.any()
    r = render(QUAD, flipped, resolution=8, cull_backfaces=False)
    assert r.valid.sum() > 0
    assert (r.image[r.valid] > 0).all()


def test_degenerate_outside_and_huge_triangles():
    pts = np.vstack([QUAD, [[0, 0, 0], [0, 0, 0], [1, 1, 0]],  # degenerate
                     [[50, 50, 0], [51, 50, 0], [50, 51, 0]],  # outside the window
                     [[-1e3, -1e3, -5], [1e3, -1e3, -5], [0, 1e3, -5]]])  # huge, behind
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12]])
    r = render(pts, tris, resolution=600, bounds=((-1, -1), (1, 1)))
    assert set(np.unique(r.face_id)) == {0, 1}  # the quad hides the huge triangle
    r2 = render(pts, tris[[4]], resolution=1500, bounds=((-1, -1), (1, 1)))
    assert r2.valid.all()


def test_project_unproject_round_trip_and_default_framing():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3)) * [3.0, 1.0, 1.0] + [10, -4, 0]
    tris = np.array([[0, 1, 2], [3, 4, 5]])
    r = render(pts, tris, resolution=100, margin=0.05)
    q = r.project(pts)
    np.testing.assert_allclose(r.unproject(q), pts[:, :2], atol=1e-9)
    used = r.project(pts[np.unique(tris)])
    assert used.min() >= -0.5 and used.max() <= 99.5


def test_bad_input_raises():
    with pytest.raises(MeshError):
        render(QUAD, np.array([[0, 1, 7]]))
    with pytest.raises(MeshError):
        render(QUAD * np.nan, QUAD_TRIS)
    assert not render(QUAD, np.zeros((0, 3), int), resolution=4).valid.any()


def test_albedo_and_light():
    dark = render(QUAD, QUAD_TRIS, resolution=8, albedo=np.array([0.2, 0.2]))
    bright = render(QUAD, QUAD_TRIS, resolution=8, albedo=np.array([1.0, 1.0]))
    assert dark.image.mean() < bright.image.mean()
    grazing = render(QUAD, QUAD_TRIS, resolution=8, light=[1, 0, 0])
    frontal = render(QUAD, QUAD_TRIS, resolution=8, light=[0, 0, 1])
    assert grazing.image.mean() < frontal.image.mean()
