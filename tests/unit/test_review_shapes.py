"""Per-shape review images: the windowed re-render matches a full render, framing is shared,
the heat map follows the displacement."""

import numpy as np
import pytest

from facedt_usd.review.shapes import (
    ShapeFace,
    _tile,
    _update_tile,
    compose_shape_image,
    nice_scale,
    prepare_views,
    shape_tiles,
)
from tests.unit.test_correct import face_mesh


def _face(offsets):
    mesh = face_mesh()
    off = np.asarray(offsets, float)
    return ShapeFace(name="f", points=mesh.points, triangles=mesh.triangles,
                     components=mesh.components, offsets=off,
                     magnitude_mm=np.linalg.norm(off, axis=2) * 100.0,
                     landmark_points=np.zeros((0, 3)))


def _bump(points, centre, amount, radius=0.25):
    d = np.linalg.norm(points[:, :2] - np.asarray(centre), axis=1)
    w = np.exp(-(d / radius) ** 2)
    w[w < 1e-3] = 0
    return np.outer(w, [0.0, -amount, amount])


@pytest.fixture(scope="module")
def face():
    pts = face_mesh().points
    return _face([_bump(pts, (0.3, 0.3), 0.15), np.zeros_like(pts), _bump(pts, (0, -0.4), 0.3)])


@pytest.fixture(scope="module")
def views(face):
    return prepare_views(face, resolution=96)


def test_windowed_render_matches_the_full_render(face, views):
    for k in (0, 2):
        tiles = shape_tiles(face, views, k, scale_mm=40.0)
        for v, got in enumerate(tiles):
            full = _tile((face.points + face.offsets[k]) @ views.rotations[v],
                         face.magnitude_mm[k], views.average[v], views.triangles[v],
                         views.bounds[v], 96, 40.0)
            diff = np.abs(got.astype(int) - full.astype(int)).max(axis=2)
            # the same pixels up to smoothing at the window's edge and sub-threshold motion
            assert (diff > 12).mean() < 0.003, (k, v, (diff > 12).mean())
            assert (got != views.neutral[v]).any()


def test_still_shape_is_the_neutral_and_framing_is_shared(face, views):
    tiles = shape_tiles(face, views, 1, scale_mm=10.0)
    for v, t in enumerate(tiles):
        assert np.array_equal(t, views.neutral[v])
    assert len(views.bounds) == 2 and views.bounds[0] != views.bounds[1]  # front, 3/4


def test_heat_map_where_it_moves(face, views):
    t = shape_tiles(face, views, 0, scale_mm=float(face.magnitude_mm[0].max()))[0]
    colour = np.ptp(t.astype(int), axis=2) > 40  # grey has equal channels
    rows, cols = np.nonzero(colour)
    assert len(rows) > 20
    # the bump is at canonical (+0.3, +0.3): the right (image +x) upper (image -y) quarter
    (x0, y0), (x1, y1) = views.bounds[0]
    cx = (0.3 - x0) / (x1 - x0) * 96
    cy = (y1 - 0.3) / (y1 - y0) * 96
    assert abs(cols.mean() - cx) < 12 and abs(rows.mean() - cy) < 12


def test_proxy_is_smaller_and_keeps_pieces_apart(face, views):
    assert all(len(t) <= len(face.triangles) for t in views.triangles)
    avg = views.average[0]
    # every cluster averages vertices of one connected piece only
    members = avg.tocoo()
    comp = face.components[members.col]
    per = {}
    for c, p in zip(members.row, comp):
        per.setdefault(c, set()).add(p)
    assert all(len(s) == 1 for s in per.values())


def test_nice_scale_and_composition(face, views):
    assert nice_scale(9.64) == 10.0 and nice_scale(10.1) == 15.0 and nice_scale(0.0) == 0.01
    assert nice_scale(42) == 50.0 and nice_scale(2.0) == 2.0
    t = shape_tiles(face, views, 0, 20.0)
    img = compose_shape_image("x", ["a", "b", "c", "d"],
                              [("front", [views.neutral[0], t[0]] * 2),
                               ("three-quarter", [views.neutral[1], t[1]] * 2)], [20.0, 20.0])
    assert img.dtype == np.uint8 and img.shape[0] == 2 * 24 + 2 * 96
    assert img.shape[1] == 4 * 96 + 2 * 78


def test_update_tile_without_motion_returns_a_copy(views, face):
    c = views.centres[0]
    t = _update_tile(views.neutral[0], views.pixels[0], c.copy(), np.zeros(len(c)),
                     views.triangles[0],
                     views.bounds[0], 96, 1.0, views.boxes[0])
    assert np.array_equal(t, views.neutral[0]) and t is not views.neutral[0]
