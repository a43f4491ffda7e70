"""The landmark step of a dense face: the decimated copy, the windowed renders, the local loops."""

import dataclasses

import numpy as np
import pytest

from facedt_usd.config import Config, LandmarkConfig, RenderConfig
from facedt_usd.errors import UsageError
from facedt_usd.landmarks.correct import correct_eyes_mouth, vertex_visibility
from facedt_usd.landmarks.dense import drawing, view_boxes, window_render
from facedt_usd.landmarks.facing import piece_orientation
from facedt_usd.landmarks.locate import locate_landmarks
from facedt_usd.landmarks.proxy import box_mask, decimate, triangle_boxes, window_triangles
from facedt_usd.mesh import FaceMesh, triangle_normals
from facedt_usd.raster import _covering, frame_of_box, render
from tests.unit.test_correct import face_mesh
from tests.unit.test_locate import BoxDetector, _with_shell

RC = RenderConfig(resolution=256)
# every test face here has more triangles than this: they take the dense path
DENSE = LandmarkConfig(detect_max_triangles=1000)
FULL = LandmarkConfig(detect_max_triangles=0)


def _turned(mesh):
    """The mesh's points turned a little about X and Y (no axis-aligned faces)."""
    a, b = np.radians(20.0), np.radians(-15.0)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    return mesh.points @ rx @ ry


def test_decimate_keeps_pieces_apart_and_the_winding():
    mesh = _with_shell(face_mesh(n=121), 0.004)  # a thin shell a hair in front of the nose
    prox = decimate(mesh.points, mesh.triangles, mesh.components, mesh.used_vertices, 0.05)
    assert 0 < len(prox.triangles) < len(mesh.triangles) / 4
    # every copy vertex gathers vertices of one piece, within its cell
    lab = prox.cluster[mesh.used_vertices]
    comp = mesh.components[mesh.used_vertices]
    first = np.full(len(prox.points), -1)
    first[lab[::-1]] = comp[::-1]
    assert (first[lab] == comp).all()
    off = np.abs(mesh.points[mesh.used_vertices] - prox.points[lab]).max()
    assert off <= 0.05
    # each copy triangle names the mesh triangle it came from: same piece, same facing
    assert (mesh.triangle_components[prox.origin] == first[prox.triangles[:, 0]]).all()
    n_copy = triangle_normals(prox.points, prox.triangles, normalize=False)
    n_mesh = triangle_normals(mesh.points, mesh.triangles[prox.origin], normalize=False)
    assert ((n_copy * n_mesh).sum(axis=1) > 0).mean() > 0.99
    # no triangle twice, and the same copy from the same input
    key = np.sort(prox.triangles, axis=1)
    assert len(np.unique(key, axis=0)) == len(key)
    again = decimate(mesh.points, mesh.triangles, mesh.components, mesh.used_vertices, 0.05)
    for f in ("points", "triangles", "origin", "cluster"):
        assert np.array_equal(getattr(prox, f), getattr(again, f))


def test_triangle_boxes_are_the_renderer_s():
    mesh = face_mesh(n=61)
    pts = _turned(mesh)
    r = render(pts, mesh.triangles, resolution=97)
    pix = r.project(pts)
    c0, c1, r0, r1 = triangle_boxes(pix, mesh.triangles, r.shape)
    cand, bx0, by0, w, h = _covering(pix, mesh.triangles, 97)
    some = np.flatnonzero((c1 >= c0) & (r1 >= r0))
    assert np.array_equal(some, cand)
    assert np.array_equal(c0[cand], bx0) and np.array_equal(r0[cand], by0)
    assert np.array_equal(c1[cand] - c0[cand] + 1, w) and np.array_equal(r1[cand] - r0[cand] + 1, h)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_windowed_render_is_the_full_render_on_its_pixels(seed):
    rng = np.random.default_rng(seed)
    mesh = _with_shell(face_mesh(n=101), 0.01)
    pts = _turned(mesh)
    full = render(pts, mesh.triangles, resolution=128, shade=False)
    boxes = [(*xy, *(xy + rng.uniform(0, 20, 2))) for xy in rng.uniform(-10, 130, (12, 2))]
    need = box_mask(full.shape, boxes)
    other = box_mask(full.shape, boxes[:3])
    sub = rng.random(len(mesh.triangles)) < 0.7
    b = view_boxes(mesh, pts, full)
    sel, sel2 = window_triangles(b, need, other)
    assert len(sel) < len(mesh.triangles)
    assert np.array_equal(sel2, window_triangles(b, other)[0])
    win = window_render(pts, mesh.triangles, full, need, sel)
    for f in ("face_id", "bary", "depth", "normal"):
        assert np.array_equal(getattr(win, f)[need], getattr(full, f)[need]), f
    assert (win.face_id[~need] == -1).all() and (win.depth[~need] == 0).all()
    # a subset of the triangles: the full render of that subset, on those pixels
    part = render(pts, mesh.triangles[sub], resolution=128, shade=False,
                  frame=(full.scale, full.offset))
    win = window_render(pts, mesh.triangles, full, need, sel, subset=sub)
    ids = np.flatnonzero(sub)
    want = np.where(part.face_id >= 0, ids[np.maximum(part.face_id, 0)], -1)
    assert np.array_equal(win.face_id[need], want[need])
    assert np.array_equal(win.depth[need], part.depth[need])


def test_the_frame_of_a_box_is_the_default_framing():
    pts = _turned(face_mesh(n=31))
    r = render(pts, face_mesh(n=31).triangles, resolution=200, margin=0.07)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    scale, offset = frame_of_box(lo, hi, 200, 0.07)
    assert scale == r.scale and np.array_equal(offset, r.offset)


def test_loops_near_every_vertex_are_the_mesh_s_loops():
    mesh = face_mesh()
    pts = mesh.points
    r = render(pts, mesh.triangles, resolution=256)
    vis = vertex_visibility(r, pts)
    from tests.unit.test_correct import truth_ids

    ids = truth_ids(mesh)
    rng = np.random.default_rng(3)
    moved = ids.copy()
    moved[36:68] = np.where(rng.random(32) < 0.5, ids[36:68], ids[36:68] + 1)
    args = dict(visible=vis, detected=r.project(pts[ids]), to_image=r.project, blend=0.7,
                skin=mesh.used_vertices)
    a = correct_eyes_mouth(mesh, pts, moved, **args)
    b = correct_eyes_mouth(mesh, pts, moved, near=np.ones(mesh.n_points, bool), **args)
    assert np.array_equal(a.vertex_ids, b.vertex_ids) and a.reasons == b.reasons
    assert a.reasons["mouth"].startswith("corrected")
    for k in a.loops:
        assert np.array_equal(a.loops[k], b.loops[k])
    # near only round the left eye: that eye is corrected as before, the others left alone
    left = np.abs(pts[:, :2] - pts[ids[42:48]].mean(axis=0)[:2]).max(axis=1) < 0.3
    c = correct_eyes_mouth(mesh, pts, moved, near=left, **args)
    assert np.array_equal(c.vertex_ids[42:48], a.vertex_ids[42:48])
    assert c.reasons["eye_right"].startswith("left alone")
    with pytest.raises(Exception, match="near must be"):
        correct_eyes_mouth(mesh, pts, moved, near=np.ones(3, bool), **args)


def _dense_face():
    return face_mesh(n=161)  # 50k triangles


def test_a_dense_face_is_detected_on_its_copy_and_lifted_onto_its_own_vertices():
    mesh = _dense_face()
    det_full, det_dense = BoxDetector(), BoxDetector()
    full = locate_landmarks(mesh, mesh.points, det_full, FULL, RC)
    dense = locate_landmarks(mesh, mesh.points, det_dense, DENSE, RC)
    assert dense.view == full.view == "+Z" and dense.confidence > 0.9
    assert (dense.vertex_ids >= 0).all() and (dense.vertex_ids < mesh.n_points).all()
    assert mesh.used_vertices[dense.vertex_ids].all()
    step = 2.0 / 160
    d = np.linalg.norm(mesh.points[dense.vertex_ids] - mesh.points[full.vertex_ids], axis=1)
    assert np.median(d) <= 2 * step and d.max() < 0.05, d
    assert dense.correction["mouth"].startswith("corrected")
    assert dense.correction["eye_left"].startswith("corrected")
    # the result's render is the copy's, its face ids naming the mesh's triangles
    fid = dense.raster.face_id[dense.raster.valid]
    assert fid.max() < len(mesh.triangles) and (dense.raster.image[dense.raster.valid] > 0).all()
    # the detector saw a copy: fewer triangles, the same framing (axis view)
    assert dense.raster.scale == full.raster.scale
    assert np.array_equal(dense.raster.offset, full.raster.offset)


def test_a_dense_face_wound_inwards_is_drawn_from_outside():
    base = _dense_face()
    deep = base.points * [1.0, 1.0, 3.0]  # a deeper dome: its winding is known (score 0.6)
    mesh = FaceMesh.from_triangles(deep, base.triangles, name="/Synth/Deep")
    assert piece_orientation(deep, mesh.triangles, mesh.triangle_components)[0] > 0.5
    flipped = FaceMesh.from_triangles(deep, mesh.triangles[:, ::-1], name="/Synth/Flip")
    plain = locate_landmarks(mesh, mesh.points, BoxDetector(), DENSE, RC)
    res = locate_landmarks(flipped, flipped.points, BoxDetector(), DENSE, RC)
    assert res.view == "+Z"
    d = np.linalg.norm(mesh.points[res.vertex_ids] - mesh.points[plain.vertex_ids], axis=1)
    assert np.median(d) < 0.03
    cfg = dataclasses.replace(DENSE, redraw_inward=False)
    with pytest.raises(Exception):  # only the back faces show: no face in any view
        locate_landmarks(flipped, flipped.points, BoxDetector(), cfg, RC)


def test_a_dense_face_with_a_triangle_mask_and_a_turned_frame():
    base = _dense_face()
    mesh = _with_shell(base, 0.2)  # a prop far in front of the nose, left out of the drawing
    keep = np.arange(len(mesh.triangles)) < len(base.triangles)
    res = locate_landmarks(mesh, mesh.points, BoxDetector(), DENSE, RC, triangle_mask=keep)
    assert (res.vertex_ids < base.n_points).all()  # nothing on the prop
    ref = locate_landmarks(base, base.points, BoxDetector(), DENSE, RC)
    assert np.array_equal(res.vertex_ids, ref.vertex_ids)
    # the face turned to look along +X is found in the +X axis view, the same ids
    rot = np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])
    turned = locate_landmarks(base, base.points @ rot, BoxDetector(), DENSE, RC)
    assert turned.view == "+X" and np.array_equal(turned.vertex_ids, ref.vertex_ids)


def test_a_small_face_never_takes_the_dense_path():
    mesh = face_mesh()
    a = locate_landmarks(mesh, mesh.points, BoxDetector(), LandmarkConfig(), RC)
    b = locate_landmarks(mesh, mesh.points, BoxDetector(), FULL, RC)
    for f in ("vertex_ids", "refined", "detected"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert np.array_equal(a.raster.image, b.raster.image)
    assert np.array_equal(a.raster.face_id, b.raster.face_id)


@pytest.mark.parametrize("values, msg", [
    ({"landmarks.detect_cell": 0.0}, "detect_cell"),
    ({"landmarks.detect_max_triangles": -1}, "detect_max_triangles"),
    ({"landmarks.correction_window": -0.1}, "correction_window"),
])
def test_bad_dense_options(values, msg):
    with pytest.raises(UsageError, match=msg):
        Config.from_dict(values)


def test_the_drawing_s_skin_is_the_largest_piece():
    mesh = _with_shell(_dense_face(), 0.004)
    d = drawing(mesh, mesh.points, None, DENSE, RC)
    assert d.skin_piece == int(mesh.components[0])
    assert np.array_equal(d.skin_mask, mesh.triangle_components == d.skin_piece)
    assert len(d.tris) < len(mesh.triangles) / 4 and not d.inward.any()
    assert d.row_of is None and d.full_tris is d.oriented


class _Fixed:
    """Returns the given detection whatever the image."""

    def __init__(self, points, confidence):
        self.points, self.confidence = points, confidence

    def detect(self, image, valid):
        from facedt_usd.landmarks.detection import Detection

        return Detection(points=self.points.copy(), confidence=self.confidence, details={})


def test_given_the_same_detection_the_windows_lift_what_the_whole_render_lifts():
    """The dense path differs from the full one only by what the detector sees: fed the dense
    path's detected points, the full path's ring search, lift, lip rule and correction give
    the same ids (an axis view frames the copy as the mesh)."""
    mesh = _with_shell(_dense_face(), 0.004)
    dense = locate_landmarks(mesh, mesh.points, BoxDetector(), DENSE, RC)
    full = locate_landmarks(mesh, mesh.points, _Fixed(dense.detected, dense.confidence), FULL,
                            RC)
    assert np.array_equal(full.refined, dense.refined)
    assert np.array_equal(full.vertex_ids, dense.vertex_ids)
    assert full.correction == dense.correction
    assert np.array_equal(full.moved_onto_skin, dense.moved_onto_skin)
