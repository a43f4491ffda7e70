"""One face's landmark step on a synthetic face, with fake detectors that read the render."""

from dataclasses import replace

import numpy as np
import pytest

from facedt_usd.config import LandmarkConfig, RenderConfig
from facedt_usd.errors import LandmarkError, LandmarkIdsError
from facedt_usd.landmarks.detector import Detection
from facedt_usd.landmarks.ibug import mask
from facedt_usd.landmarks.locate import locate_landmarks
from tests.unit.test_correct import HOLES, face_mesh

EYES = (HOLES["eye_right"][:2], HOLES["eye_left"][:2])
RX, RY = HOLES["eye_right"][2:]
MOUTH = HOLES["mouth"]


def layout():
    """(68, 2) canonical XY of the fake detections: lids and inner lips on the hole's centre line
    (empty pixels), corners slightly inside the holes, the rest on the skin."""
    p = np.zeros((68, 2))
    p[0:17] = np.stack(
        [np.linspace(-0.9, 0.9, 17), -0.2 - 0.6 * np.cos(np.linspace(-1.2, 1.2, 17))], 1
    )
    p[17:27] = np.stack(
        [np.r_[np.linspace(-0.6, -0.2, 5), np.linspace(0.2, 0.6, 5)], np.full(10, 0.55)], 1
    )
    p[27:36] = np.stack(
        [
            np.r_[0, 0, 0, 0, -0.1, -0.05, 0, 0.05, 0.1],
            np.r_[0.25, 0.15, 0.05, -0.05, -0.15, -0.16, -0.17, -0.16, -0.15],
        ],
        1,
    )
    for base, (cx, cy) in ((36, EYES[0]), (42, EYES[1])):
        p[base : base + 6] = [
            (cx - RX + 0.02, cy),
            (cx - RX / 3, cy + 0.01),
            (cx + RX / 3, cy + 0.01),
            (cx + RX - 0.02, cy),
            (cx + RX / 3, cy - 0.01),
            (cx - RX / 3, cy - 0.01),
        ]
    cx, cy, rx, ry = MOUTH
    t = np.linspace(np.pi, -np.pi, 12, endpoint=False)
    p[48:60] = np.stack([cx + 1.3 * rx * np.cos(t), cy + 3 * ry * np.sin(t)], 1)
    p[60:68] = [
        (cx - rx + 0.02, cy),
        (cx - rx / 2, cy + 0.01),
        (cx, cy + 0.01),
        (cx + rx / 2, cy + 0.01),
        (cx + rx - 0.02, cy),
        (cx + rx / 2, cy - 0.01),
        (cx, cy - 0.01),
        (cx - rx / 2, cy - 0.01),
    ]
    return p


class BoxDetector:
    """Places the layout in the bounding box of the coverage mask; confidence = coverage."""

    name = "box"

    def __init__(self, scale=1.0):
        self.scale = scale
        self.calls = 0

    def detect(self, image, valid):
        self.calls += 1
        rows, cols = np.nonzero(valid)
        if len(rows) == 0:
            raise LandmarkError("empty render")
        x0, x1, y0, y1 = cols.min(), cols.max(), rows.min(), rows.max()
        lay = layout()
        pts = np.stack(
            [x0 + (lay[:, 0] + 1) / 2 * (x1 - x0), y0 + (1 - lay[:, 1]) / 2 * (y1 - y0)], 1
        )
        conf = float(min(1.0, valid.mean() / 0.7)) * self.scale
        return Detection(points=pts, confidence=conf, details={"coverage": float(valid.mean())})


RC = RenderConfig(resolution=256)


def test_front_view_pipeline():
    mesh = face_mesh()
    res = locate_landmarks(mesh, mesh.points, BoxDetector(), LandmarkConfig(), RC)
    assert res.view == "+Z" and res.confidence > 0.9
    assert np.allclose(res.view_rotation, np.eye(3))
    assert res.moved[[37, 38, 40, 41, 61, 62, 63]].all()  # detected inside the holes
    assert not res.moved[27:36].any()
    assert (res.vertex_ids >= 0).all()
    p = mesh.points
    for base, (cx, cy) in ((36, EYES[0]), (42, EYES[1])):
        assert abs(p[res.vertex_ids[base], 0] - (cx - RX)) < 0.04
        assert abs(p[res.vertex_ids[base + 3], 0] - (cx + RX)) < 0.04
        assert p[res.vertex_ids[base + 1], 1] > cy and p[res.vertex_ids[base + 4], 1] < cy
    assert res.corrected.any() and not res.corrected[:36].any()
    assert (res.used == mask("inner")).all() and res.used.sum() == 46
    assert res.correction["mouth"].startswith("corrected")
    assert res.refined.dtype == np.int64 and res.detected.shape == (68, 2)
    assert res.source == "detector" and res.detector_figures == {"coverage": pytest.approx(
        float(res.raster.valid.mean()))}
    assert [v["view"] for v in res.views_tried] == ["+Z"] and len(res.not_found) == 0


def test_no_correction_option():
    mesh = face_mesh()
    res = locate_landmarks(
        mesh, mesh.points, BoxDetector(), LandmarkConfig(correct_eyes_mouth=False, subset="all"), RC
    )
    assert not res.corrected.any() and res.used.all()


def test_override_skips_detection():
    mesh = face_mesh()
    det = BoxDetector()
    ids = np.arange(68, dtype=np.int64) * 10
    ids[:17] = -1
    res = locate_landmarks(
        mesh, mesh.points, det, LandmarkConfig(subset="all"), RC, override_ids=ids
    )
    assert det.calls == 0 and res.view == "override" and res.confidence == 1.0
    assert (res.vertex_ids == ids).all() and (res.used == (ids >= 0)).all()
    assert np.isnan(res.detected[0]).all() and np.isfinite(res.detected[20]).all()
    assert res.source == "override" and np.allclose(res.view_rotation, np.eye(3))
    with pytest.raises(LandmarkIdsError, match="/Synth/Face"):
        locate_landmarks(
            mesh, mesh.points, det, LandmarkConfig(), RC, override_ids=np.full(68, mesh.n_points)
        )
    with pytest.raises(LandmarkIdsError):
        locate_landmarks(
            mesh, mesh.points, det, LandmarkConfig(), RC, override_ids=np.zeros(5, int)
        )


def test_low_confidence_everywhere_raises():
    mesh = face_mesh()
    det = BoxDetector(scale=0.1)
    with pytest.raises(LandmarkError) as err:
        locate_landmarks(mesh, mesh.points, det, LandmarkConfig(min_confidence=0.5), RC)
    msg = str(err.value)
    assert "/Synth/Face" in msg and "primvars:facedt:landmarks" in msg and "review image" in msg
    # +Z, 15 other axis views, the view along the way the sheet faces with either up of the
    # axis views looking that way (+Z up+Y, +Z up-Y) and 6 yaw/pitch steps round each, 3 head
    # windows of the +Z view and 3 of each of the 3 other upright axis views the sheet stands
    # in as tall as wide (-Z, +X and -X edge-on)
    assert det.calls == 33 + 9
    det = BoxDetector(scale=0.1)
    with pytest.raises(LandmarkError):
        locate_landmarks(mesh, mesh.points, det, LandmarkConfig(facing_min=0.0), RC)
    assert det.calls == 25 + 9  # no facing view


def test_wrong_front_finds_the_face():
    mesh = face_mesh()
    # the face now looks along +X: (x, y, z) -> (z, y, -x)
    rot = np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])
    pts = mesh.points @ rot
    res = locate_landmarks(mesh, pts, BoxDetector(), LandmarkConfig(), RC)
    assert res.view == "+X", res.views_tried
    # the axis view passes, so it is kept as the +Z view would be: no turns tried around it
    assert len(res.views_tried) == 16, res.views_tried
    r = np.asarray(res.view_rotation)
    assert np.allclose(pts @ r, mesh.points, atol=1e-9)
    p = mesh.points  # ids refer to the mesh whatever the view
    assert abs(p[res.vertex_ids[36], 0] - (EYES[0][0] - RX)) < 0.04


def test_a_z_up_face_looking_along_x_read_as_y_up_is_found():
    """A Z-up asset turned to look along +X, referenced into a Y-up shot without a corrective
    rotation: its up is the shot's +Z and its front +X."""
    from facedt_usd.landmarks.locate import candidate_views

    mesh = face_mesh()
    rot = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])  # front +Z -> +X, up +Y -> +Z
    pts = mesh.points @ rot
    views = dict(candidate_views())
    assert len(views) == 16
    assert np.allclose(pts @ views["+X up+Z"], mesh.points, atol=1e-9)
    # every view is a proper rotation and no two are the same
    mats = np.array(list(views.values()))
    assert np.allclose(np.linalg.det(mats), 1.0)
    assert len({tuple(np.round(m, 6).ravel()) for m in mats}) == 16


class UprightSquareDetector(BoxDetector):
    """Sure only of a frontal, upright view of the domed square: its outline fills its
    bounding box (a turned square is a parallelogram), the box is square (a square turned about
    one axis is a rectangle) and more of its holes lie in the upper half (two eyes) than in the
    lower (the mouth)."""

    def detect(self, image, valid):
        det = super().detect(image, valid)
        rows, cols = np.nonzero(valid)
        box = valid[rows.min():rows.max() + 1, cols.min():cols.max() + 1]
        h = box.shape[0] // 2
        holes_up, holes_down = (~box[:h]).sum(), (~box[h:]).sum()
        fill = float(box.mean())
        square = 1.0 - abs(np.log(box.shape[1] / box.shape[0])) / 0.05
        conf = float(np.clip((fill - 0.8) / 0.15, 0.0, 1.0) * np.clip(square, 0.0, 1.0)) \
            if holes_up > holes_down else 0.0
        return Detection(points=det.points, confidence=conf, details={"fill": fill})


def _turned(yaw_deg, pitch_deg):
    """Row-vector rotation: pitch about +X, then yaw about the up axis +Y (a scan taken from
    above and from the side, upright)."""
    a, b = np.radians(yaw_deg), np.radians(pitch_deg)
    yaw = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    pitch = np.array([[1, 0, 0], [0, np.cos(b), np.sin(b)], [0, -np.sin(b), np.cos(b)]])
    return pitch @ yaw


def test_an_open_sheet_turned_off_every_axis_view_is_looked_at_the_way_it_faces():
    """A front scan taken from the side (a sheet facing 40° / 35° off any axis): no axis view
    nor a small turn round one shows it square on; the view along its area-weighted normal
    does (landmarks.facing_min)."""
    mesh = face_mesh()
    pts = mesh.points @ _turned(40.0, 35.0)
    with pytest.raises(LandmarkError):
        locate_landmarks(mesh, pts, UprightSquareDetector(), LandmarkConfig(facing_min=0.0), RC)
    res = locate_landmarks(mesh, pts, UprightSquareDetector(), LandmarkConfig(), RC)
    assert "facing" in res.view and res.confidence > 0.5, res.views_tried
    # the view shows the sheet as it was modelled: facing +Z, upright
    back = pts @ np.asarray(res.view_rotation)
    n = np.cross(back[mesh.triangles[:, 1]] - back[mesh.triangles[:, 0]],
                 back[mesh.triangles[:, 2]] - back[mesh.triangles[:, 0]]).sum(0)
    assert n[2] / np.linalg.norm(n) > 0.999
    p = mesh.points
    assert abs(p[res.vertex_ids[36], 0] - (EYES[0][0] - RX)) < 0.06
    assert p[res.vertex_ids[37], 1] > MOUTH[1] + 0.5  # an eye point, not the mouth's


def test_a_closed_surface_faces_no_way():
    from facedt_usd.landmarks.facing import surface_facing

    mesh = face_mesh()
    f = surface_facing(mesh.points, mesh.triangles, 0.3)
    assert f is not None and f[2] > 0.99
    # the same sheet and its mirror image, back to back: closed, no direction
    both = np.vstack([mesh.triangles, mesh.triangles[:, ::-1] + mesh.n_points])
    pts = np.vstack([mesh.points, mesh.points * [1, 1, -1]])
    assert surface_facing(pts, both, 0.3) is None
    assert surface_facing(mesh.points, mesh.triangles, 0.0) is None  # off


def test_try_orientations_keeps_best():
    mesh = face_mesh()
    det = BoxDetector()
    res = locate_landmarks(mesh, mesh.points, det, LandmarkConfig(), RC, try_orientations=True)
    # the 16 axis views (every front along an axis with its up along Y or Z) + 6 turns
    assert det.calls == 22 and res.view == "+Z"
    assert len(res.views_tried) == 22


def _with_shell(mesh, lift):
    """The face plus a small separate patch ``lift`` in front of its nose (a shell piece)."""
    xs = np.linspace(-0.15, 0.15, 7)
    ys = np.linspace(-0.22, 0.12, 9)
    x, y = np.meshgrid(xs, ys)
    z = 0.3 * (1 - 0.5 * x**2 - 0.5 * y**2) + lift
    sp = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    idx = np.arange(sp.shape[0]).reshape(len(ys), len(xs)) + mesh.n_points
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tris = np.concatenate([mesh.triangles, np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    from facedt_usd.mesh import FaceMesh

    return FaceMesh.from_triangles(np.concatenate([mesh.points, sp]), tris, name="/Synth/Shell")


def test_points_lifted_onto_a_thin_shell_move_onto_the_skin():
    base = face_mesh()
    thin = _with_shell(base, 0.004)
    res = locate_landmarks(thin, thin.points, BoxDetector(), LandmarkConfig(), RC)
    nose = np.arange(27, 36)
    assert len(res.moved_onto_skin), "the shell caught no landmark"
    assert set(res.moved_onto_skin.tolist()) <= set(range(68))
    assert (res.vertex_ids[nose] < base.n_points).all()  # every nose point back on the skin
    plain = locate_landmarks(base, base.points, BoxDetector(), LandmarkConfig(), RC)
    d = np.linalg.norm(base.points[res.vertex_ids[nose]] - base.points[plain.vertex_ids[nose]],
                       axis=1)
    assert d.max() < 0.06  # within about a grid step of where the bare face puts them
    # a piece well in front of the skin is not the skin's, and snapping does not take its
    # points: with the worn rule off (below, the rule), they stay on it
    far = _with_shell(base, 0.2)
    res = locate_landmarks(far, far.points, BoxDetector(), LandmarkConfig(worn_touch=0.0), RC)
    assert (res.vertex_ids[nose] >= base.n_points).any() and not len(res.moved_onto_skin)
    # skin_snap is the config key: snapping off, the thin shell keeps its points too
    off = locate_landmarks(thin, thin.points, BoxDetector(), LandmarkConfig(skin_snap=0.0), RC)
    assert not len(off.moved_onto_skin) and (off.vertex_ids[nose] >= base.n_points).any()


def test_too_few_landmarks_on_the_mesh_follows_min_found_fraction():
    mesh = face_mesh()
    res = locate_landmarks(mesh, mesh.points, BoxDetector(), LandmarkConfig(), RC)
    assert res.used.sum() == 46  # every inner landmark on the mesh: any fraction <= 1 passes
    locate_landmarks(mesh, mesh.points, BoxDetector(), LandmarkConfig(min_found_fraction=1.0),
                     RC)

    class Outside(BoxDetector):
        """Half of the points far outside the image: the ring search finds no pixel for them."""

        def detect(self, image, valid):
            d = super().detect(image, valid)
            pts = d.points.copy()
            pts[::2] = -500.0
            return Detection(points=pts, confidence=d.confidence)

    plain = dict(correct_eyes_mouth=False)  # the correction would put eye/mouth points back
    with pytest.raises(LandmarkError, match="landed on the mesh"):
        locate_landmarks(mesh, mesh.points, Outside(),
                         LandmarkConfig(min_found_fraction=0.6, **plain), RC)
    res = locate_landmarks(mesh, mesh.points, Outside(),
                           LandmarkConfig(min_found_fraction=0.3, **plain), RC)
    assert 0.3 * 46 <= res.used.sum() < 0.6 * 46 and len(res.not_found) == 34


def test_the_skin_raster_is_a_render_of_the_skin_alone():
    # a skin with a ball in front of it and one behind: where the detection render shows the
    # ball, the correction's visibility must see the skin behind it, as a skin-only render does
    from facedt_usd.landmarks.correct import vertex_visibility
    from facedt_usd.landmarks.locate import _raster_bounds, _skin_raster
    from facedt_usd.raster import render
    from tests.unit.test_pieces import grid, octa_sphere

    g, gt = grid(41)
    e, et = octa_sphere(3)
    parts = [(g, gt), (0.25 * e + [0.3, 0.2, 0.8], et), (0.2 * e + [-0.4, -0.3, -0.5], et)]
    pts = np.vstack([p for p, _ in parts])
    offs = np.cumsum([0] + [len(p) for p, _ in parts])
    tris = np.vstack([t + o for (_, t), o in zip(parts, offs)])
    skin = np.zeros(len(tris), dtype=bool)
    skin[:len(gt)] = True
    rc = RenderConfig()
    drawn = render(pts, tris, resolution=rc.resolution, margin=rc.margin)
    got = _skin_raster(pts, tris, skin, drawn, None, rc)
    want = render(pts, tris[skin], resolution=rc.resolution, margin=rc.margin,
                  bounds=_raster_bounds(drawn), shade=False)
    np.testing.assert_array_equal(got.face_id >= 0, want.face_id >= 0)
    np.testing.assert_array_equal(np.where(want.face_id >= 0, got.depth, 0),
                                  np.where(want.face_id >= 0, want.depth, 0))
    np.testing.assert_array_equal(vertex_visibility(got, pts), vertex_visibility(want, pts))
    # the ball in front hides skin vertices in the detection render, not in the skin's
    assert (vertex_visibility(got, pts)[:len(g)] & ~vertex_visibility(drawn, pts)[:len(g)]).any()
    # a skin not all drawn is rendered whole
    part = _skin_raster(pts, tris, skin, drawn, np.arange(10, len(tris)), rc)
    np.testing.assert_array_equal(part.face_id >= 0, want.face_id >= 0)


class SquareFaceDetector(BoxDetector):
    """The box detector, sure of a face only when what it sees is about as tall as wide (the
    synthetic face is square; a whole character is not) and not cut by the frame."""

    def detect(self, image, valid):
        det = super().detect(image, valid)
        rows, cols = np.nonzero(valid)
        tall = (rows.max() - rows.min() + 1) / (cols.max() - cols.min() + 1)
        h, w = valid.shape
        cut = sum(int(x) for x in (rows.min() == 0, cols.min() == 0, rows.max() == h - 1,
                                   cols.max() == w - 1))
        conf = det.confidence * (1.0 if tall < 1.3 and cut < 2 else 0.1)
        return Detection(points=det.points, confidence=conf, details=det.details)


def _face_on_a_body():
    """The synthetic face with a body (a separate, larger slab) below it: one mesh, the face a
    small part of its front view."""
    from facedt_usd.mesh import FaceMesh

    face = face_mesh()
    body = np.array([[-2.0, -9.0, 0.0], [2.0, -9.0, 0.0], [2.0, -2.0, 0.0], [-2.0, -2.0, 0.0]])
    pts = np.vstack([face.points, body])
    n = len(face.points)
    tris = np.vstack([face.triangles, n + np.array([[0, 1, 2], [0, 2, 3]])])
    return FaceMesh.from_triangles(pts, tris, name="/Synth/Character"), n


def test_a_face_on_top_of_a_whole_character_is_found_through_a_head_window():
    mesh, n_face = _face_on_a_body()
    with pytest.raises(LandmarkError):
        locate_landmarks(mesh, mesh.points, SquareFaceDetector(),
                         LandmarkConfig(head_windows=()), RC)
    res = locate_landmarks(mesh, mesh.points, SquareFaceDetector(), LandmarkConfig(), RC)
    assert res.view.startswith("+Z top") and res.confidence > 0.5
    assert any(v["view"].startswith("+Z top") for v in res.views_tried)
    assert (res.vertex_ids[36:48] < n_face).all()  # the eyes on the face, not on the body
    p = mesh.points
    for base, (cx, cy) in ((36, EYES[0]), (42, EYES[1])):
        eye = p[res.vertex_ids[base:base + 6]]
        assert np.linalg.norm(eye.mean(0)[:2] - (cx, cy)) < 0.1
    assert res.correction["eye_right"].startswith("corrected")  # the face is the skin there


def test_a_whole_character_facing_x_is_found_through_a_window_of_its_axis_view():
    from facedt_usd.mesh import FaceMesh

    mesh, n_face = _face_on_a_body()
    turned = mesh.points @ np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    body = FaceMesh.from_triangles(turned, mesh.triangles, name="/Synth/Character")
    res = locate_landmarks(body, turned, SquareFaceDetector(), LandmarkConfig(), RC)
    assert res.view.startswith("+X top") and res.confidence > 0.5
    assert not any(v["view"].startswith(("-Y up", "+Y up")) for v in res.views_tried
                   if "top" in v["view"])  # lying across those views: no window there
    assert (res.vertex_ids[36:48] < n_face).all()
    for base, (cx, cy) in ((36, EYES[0]), (42, EYES[1])):
        eye = mesh.points[res.vertex_ids[base:base + 6]]  # the same vertices as unturned
        assert np.linalg.norm(eye.mean(0)[:2] - (cx, cy)) < 0.1
    # a dense one: the crop at the top of the front view, at every depth, holds the head
    dense = locate_landmarks(body, turned, SquareFaceDetector(),
                             LandmarkConfig(detect_max_triangles=1000), RC)
    assert dense.view.startswith("+X (top"), dense.view
    assert ((dense.vertex_ids[36:48] >= 0) & (dense.vertex_ids[36:48] < n_face)).all()


def test_a_whole_character_standing_along_z_is_found_at_the_top_of_an_axis_view():
    from facedt_usd.mesh import FaceMesh

    mesh, n_face = _face_on_a_body()
    lying = mesh.points @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    body = FaceMesh.from_triangles(lying, mesh.triangles, name="/Synth/Character")
    for cfg, view in ((LandmarkConfig(), "-Y up+Z top"),
                      (LandmarkConfig(detect_max_triangles=1000), "of view -Y up+Z of")):
        res = locate_landmarks(body, lying, SquareFaceDetector(), cfg, RC)
        assert view in res.view, res.view
        assert ((res.vertex_ids[36:48] >= 0) & (res.vertex_ids[36:48] < n_face)).all()


def test_seeds_on_a_small_face_frame_the_seeded_view_on_it():
    from facedt_usd.landmarks.seeds import Seeds

    mesh, n_face = _face_on_a_body()
    p = mesh.points
    near = lambda x, y: int(np.argmin(np.linalg.norm(p[:n_face, :2] - (x, y), axis=1)))  # noqa: E731
    given = {"eye_right": [*EYES[0], 0.3], "eye_left": [*EYES[1], 0.3],
             "nose_tip": near(0.0, -0.05), "mouth_right": near(MOUTH[0] - MOUTH[2], MOUTH[1]),
             "mouth_left": near(MOUTH[0] + MOUTH[2], MOUTH[1])}
    seeds = Seeds.parse(given, p, mesh.name)
    # the box detector spreads its layout over what it sees: a window as wide as the face
    cfg = LandmarkConfig(face_window=2.5)
    res = locate_landmarks(mesh, p, BoxDetector(), cfg, RC, seeds=seeds)
    assert res.view.endswith("framed")
    assert res.raster.valid.mean() > 0.5  # the face fills the render
    assert (res.vertex_ids[36:48] < n_face).all()
    with pytest.raises(LandmarkError, match="does not follow the seeds"):  # the whole frame
        locate_landmarks(mesh, p, BoxDetector(), replace(cfg, frame_below=0.0), RC, seeds=seeds)


class TopBlobDetector(BoxDetector):
    """The layout in the box of the topmost run of covered rows (a face above a gap above a
    body), always confident."""

    def detect(self, image, valid):
        self.calls += 1
        rows = np.flatnonzero(valid.any(axis=1))
        if not len(rows):
            raise LandmarkError("empty render")
        gap = np.flatnonzero(np.diff(rows) > 1)
        last = rows[gap[0]] if len(gap) else rows[-1]
        top = valid.copy()
        top[last + 1:] = False
        r, c = np.nonzero(top)
        x0, x1, y0, y1 = c.min(), c.max(), r.min(), r.max()
        lay = layout()
        pts = np.stack([x0 + (lay[:, 0] + 1) / 2 * (x1 - x0),
                        y0 + (1 - lay[:, 1]) / 2 * (y1 - y0)], 1)
        return Detection(points=pts, confidence=0.9, details={})


def test_a_face_small_in_the_frame_is_detected_again_framed_on_it():
    mesh, n_face = _face_on_a_body()
    res = locate_landmarks(mesh, mesh.points, TopBlobDetector(), LandmarkConfig(), RC)
    assert res.view == "+Z framed"
    assert [v["view"] for v in res.views_tried] == ["+Z", "+Z framed"]
    assert (res.vertex_ids[36:48] < n_face).all()
    off = locate_landmarks(mesh, mesh.points, TopBlobDetector(), LandmarkConfig(frame_below=0),
                           RC)
    assert off.view == "+Z"
    assert res.raster.scale > 2 * off.raster.scale  # the face drawn over twice as large
    whole = locate_landmarks(face_mesh(), face_mesh().points, TopBlobDetector(),
                             LandmarkConfig(), RC)
    assert whole.view == "+Z"  # a face that fills the frame is not framed again


def test_a_dense_face_is_not_framed_on_its_decimated_copy():
    """Above detect_max_triangles the detection renders draw a copy decimated for the whole
    frame: no window is tried on it and no view is framed (docs/landmarks.md, "Whole
    characters")."""
    mesh, _ = _face_on_a_body()
    cfg = LandmarkConfig(detect_max_triangles=1000)
    assert len(mesh.triangles) > 1000
    res = locate_landmarks(mesh, mesh.points, TopBlobDetector(), cfg, RC)
    assert res.view == "+Z" and [v["view"] for v in res.views_tried] == ["+Z"]


def test_a_dense_whole_character_is_found_on_a_crop_of_its_top():
    """A dense mesh no view of whose copy shows a face is cropped to the top of its front view
    (the head windows' squares) and found there, in the mesh's own vertex and face ids."""
    mesh, n_face = _face_on_a_body()
    n_face_tris = len(face_mesh().triangles)
    cfg = LandmarkConfig(detect_max_triangles=1000)
    with pytest.raises(LandmarkError):  # without the crops: refused in every view
        locate_landmarks(mesh, mesh.points, SquareFaceDetector(), replace(cfg, head_windows=()),
                         RC)
    res = locate_landmarks(mesh, mesh.points, SquareFaceDetector(), cfg, RC)
    assert res.view.endswith("of the mesh)") and res.confidence > 0.5
    assert all(v["view"].endswith("of the mesh)") for v in res.views_tried)
    assert ((res.vertex_ids[36:48] >= 0) & (res.vertex_ids[36:48] < n_face)).all()
    p = mesh.points
    for base, (cx, cy) in ((36, EYES[0]), (42, EYES[1])):
        eye = p[res.vertex_ids[base:base + 6]]
        assert np.linalg.norm(eye.mean(0)[:2] - (cx, cy)) < 0.1
    fid = res.raster.face_id[res.raster.face_id >= 0]
    assert len(fid) and fid.max() < n_face_tris  # the face's own triangles, mesh numbering


def test_seeds_on_a_small_face_of_a_dense_mesh_find_it_on_a_crop_round_them():
    """Seeds that mark a face small in a dense mesh: the face is found on the triangles round
    them, a mesh of its own (its copy decimated for it), in the mesh's numbering."""
    from facedt_usd.landmarks.seeds import Seeds

    mesh, n_face = _face_on_a_body()
    p = mesh.points
    near = lambda x, y: int(np.argmin(np.linalg.norm(p[:n_face, :2] - (x, y), axis=1)))  # noqa: E731
    given = {"eye_right": near(*EYES[0]), "eye_left": near(*EYES[1]),
             "nose_tip": near(0.0, -0.05), "mouth_right": near(MOUTH[0] - MOUTH[2], MOUTH[1]),
             "mouth_left": near(MOUTH[0] + MOUTH[2], MOUTH[1])}
    seeds = Seeds.parse(given, p, mesh.name)
    cfg = LandmarkConfig(face_window=2.5, detect_max_triangles=1000)
    res = locate_landmarks(mesh, p, BoxDetector(), cfg, RC, seeds=seeds)
    assert res.view.endswith("(round the seeds)")
    assert ((res.vertex_ids[36:48] >= 0) & (res.vertex_ids[36:48] < n_face)).all()
    assert res.vertex_ids[30] == given["nose_tip"]  # a seed keeps its own vertex
    fid = res.raster.face_id[res.raster.face_id >= 0]
    assert len(fid) and fid.max() < len(face_mesh().triangles)
    with pytest.raises(LandmarkError, match="does not follow the seeds"):  # no crop: the copy
        locate_landmarks(mesh, p, BoxDetector(), replace(cfg, frame_below=0.0), RC, seeds=seeds)


def test_a_piece_touching_nothing_of_the_face_is_looked_through():
    """A patch floating in front of the nose (a lens held off the face) touches neither the
    skin nor a piece on it: it is worn, the lift looks through it onto the skin, the
    detection is tried again without it, and the result names its vertices."""
    base = face_mesh()
    far = _with_shell(base, 0.2)
    plain = locate_landmarks(base, base.points, BoxDetector(), LandmarkConfig(), RC)
    res = locate_landmarks(far, far.points, BoxDetector(), LandmarkConfig(), RC)
    nose = np.arange(27, 36)
    assert (res.vertex_ids < base.n_points).all()  # every point on the face, none on the patch
    assert np.array_equal(res.worn, np.arange(base.n_points, far.n_points))
    d = np.linalg.norm(base.points[res.vertex_ids[nose]] - base.points[plain.vertex_ids[nose]],
                       axis=1)
    assert d.max() < 0.06
    assert [v["view"] for v in res.views_tried] == ["+Z", "+Z (worn pieces left out)"]
    # the same patch lying on the skin (0.004 in front: within worn_touch) is not worn
    thin = _with_shell(base, 0.004)
    assert not locate_landmarks(thin, thin.points, BoxDetector(), LandmarkConfig(), RC).worn.size
    # authored ids: the worn pieces are told from the ids' eyes alike
    ids = plain.vertex_ids
    auth = locate_landmarks(far, far.points, BoxDetector(), LandmarkConfig(), RC,
                            override_ids=ids)
    assert np.array_equal(auth.worn, res.worn)
