"""Eye/mouth PCA correction on a synthetic face with elliptical holes, and on ICT (shared data)."""

import os
from pathlib import Path

import numpy as np
import pytest

from facedt_usd.errors import LandmarkIdsError, MeshError
from facedt_usd.landmarks.correct import (
    REGIONS,
    correct_eyes_mouth,
    loop_axes,
    vertex_visibility,
)
from facedt_usd.mesh import FaceMesh

HOLES = {
    "eye_right": (-0.4, 0.3, 0.16, 0.06),
    "eye_left": (0.4, 0.3, 0.16, 0.06),
    "mouth": (0.0, -0.45, 0.26, 0.05),
}


def face_mesh(n=81, holes=HOLES, name="/Synth/Face"):
    """Domed grid over [-1, 1]^2 (z up to 0.3) with elliptical holes cut out."""
    xs = np.linspace(-1, 1, n)
    x, y = np.meshgrid(xs, xs)
    z = 0.3 * (1 - 0.5 * x**2 - 0.5 * y**2)
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, 1:].ravel(),
        idx[1:, :-1].ravel(),
    )
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    cen = pts[tris].mean(1)
    keep = np.ones(len(tris), bool)
    for cx, cy, rx, ry in holes.values():
        keep &= ((cen[:, 0] - cx) / rx) ** 2 + ((cen[:, 1] - cy) / ry) ** 2 > 1
    return FaceMesh.from_triangles(pts, tris[keep], name=name)


def _nearest(mesh, xy):
    d = np.linalg.norm(mesh.points[:, :2] - xy, axis=1)
    d[~mesh.used_vertices] = np.inf
    return int(np.argmin(d))


def truth_ids(mesh):
    """Landmark vertices of the synthetic face: corners at the hole ends, lids on the hole's
    rim at thirds (quarters for the lips), outer lips on an ellipse 1.3 x the hole."""
    ids = np.full(68, -1, np.int64)
    for name, (cx, cy, rx, ry) in HOLES.items():
        reg = REGIONS[name]
        ids[reg.corners[0]] = _nearest(mesh, [cx - rx, cy])
        ids[reg.corners[1]] = _nearest(mesh, [cx + rx, cy])
        for lms, sign in ((reg.upper, 1), (reg.lower, -1)):
            for lm, f in zip(lms, reg.fractions):
                x = cx - rx + 2 * rx * f
                y = cy + sign * ry * np.sqrt(max(0.0, 1 - ((x - cx) / rx) ** 2))
                ids[lm] = _nearest(mesh, [x, y])
        if name == "mouth":
            t = np.linspace(np.pi, -np.pi, 12, endpoint=False)
            for lm, tt in zip(range(48, 60), t):
                ids[lm] = _nearest(mesh, [cx + 1.3 * rx * np.cos(tt), cy + 3 * ry * np.sin(tt)])
    return ids


def perturbed(mesh, ids, rng, radius=0.06):
    """Every eye/mouth id replaced by a random vertex within ``radius`` of it."""
    out = ids.copy()
    p = mesh.points
    for name in HOLES:
        for lm in REGIONS[name].centre_from:
            d = np.linalg.norm(p - p[ids[lm]], axis=1)
            cand = np.flatnonzero((d < radius) & (d > radius / 3) & mesh.used_vertices)
            out[lm] = rng.choice(cand)
    return out


def test_corners_return_to_loop_extremes():
    mesh = face_mesh()
    rng = np.random.default_rng(3)
    ids = perturbed(mesh, truth_ids(mesh), rng)
    res = correct_eyes_mouth(mesh, mesh.points, ids)
    p = mesh.points
    for name, (cx, cy, rx, ry) in HOLES.items():
        assert res.reasons[name].startswith("corrected"), res.reasons
        reg = REGIONS[name]
        loop = res.loops[name]
        assert np.linalg.norm(p[loop, :2].mean(0) - [cx, cy]) < 0.02
        lo, hi = res.vertex_ids[list(reg.corners)]
        step = 2.0 / 80  # grid spacing: PCA's width axis may pick either of two tied vertices
        assert lo in loop and hi in loop
        assert p[lo, 0] - p[loop, 0].min() <= step + 1e-9
        assert p[loop, 0].max() - p[hi, 0] <= step + 1e-9
        assert abs(p[lo, 0] - (cx - rx)) < 0.04 and abs(p[hi, 0] - (cx + rx)) < 0.04
        for lm in reg.upper:
            assert res.vertex_ids[lm] in loop and p[res.vertex_ids[lm], 1] > cy
        for lm in reg.lower:
            assert res.vertex_ids[lm] in loop and p[res.vertex_ids[lm], 1] < cy
        # left-to-right order along the lids
        xs_up = p[res.vertex_ids[list(reg.upper)], 0]
        assert (np.diff(xs_up) > 0).all()
    assert res.corrected[[36, 39, 42, 45, 60, 64]].all()
    assert not res.corrected[:36].any() and not res.corrected[48:60].any()


def test_result_independent_of_perturbation():
    mesh = face_mesh()
    ids = truth_ids(mesh)
    a = correct_eyes_mouth(mesh, mesh.points, perturbed(mesh, ids, np.random.default_rng(1)))
    b = correct_eyes_mouth(mesh, mesh.points, perturbed(mesh, ids, np.random.default_rng(2)))
    members = [i for r in REGIONS.values() for i in r.members]
    assert (a.vertex_ids[members] == b.vertex_ids[members]).all()


def test_sealed_mesh_left_alone_with_reason():
    mesh = face_mesh(holes={})
    ids = np.arange(68, dtype=np.int64) * 50
    res = correct_eyes_mouth(mesh, mesh.points, ids)
    assert (res.vertex_ids == ids).all() and not res.corrected.any()
    assert all(v.startswith("left alone") for v in res.reasons.values())


def test_implausible_loop_rejected():
    # one huge hole under the right eye's landmarks: far wider than the landmark spread
    holes = {"eye_right": (-0.4, 0.3, 0.55, 0.1)}
    mesh = face_mesh(holes=holes)
    p = mesh.points
    ids = np.full(68, -1, np.int64)
    for k, lm in enumerate(range(36, 42)):
        ids[lm] = int(np.argmin(np.linalg.norm(p[:, :2] - [-0.4 + 0.03 * (k - 3), 0.42], axis=1)))
    res = correct_eyes_mouth(mesh, p, ids, regions=("eye_right",))
    assert "width" in res.reasons["eye_right"] and not res.corrected.any()


def test_too_few_points_and_bad_input():
    mesh = face_mesh()
    res = correct_eyes_mouth(mesh, mesh.points, np.full(68, -1, np.int64))
    assert "only 0" in res.reasons["mouth"]
    with pytest.raises(LandmarkIdsError):
        correct_eyes_mouth(mesh, mesh.points, np.full(67, -1))
    with pytest.raises(LandmarkIdsError):
        correct_eyes_mouth(mesh, mesh.points, np.full(68, mesh.n_points))
    with pytest.raises(MeshError):
        correct_eyes_mouth(mesh, mesh.points[:-1], np.full(68, -1))


def test_loop_axes_height_is_in_image_plane():
    # a slit: 1.0 wide, 0.02 high, 0.3 deep (wraps back): height must still be Y, not Z
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    q = np.stack([0.5 * np.cos(t), 0.01 * np.sin(t), -0.3 * np.cos(t) ** 2], 1)
    mu, e1, h = loop_axes(q)
    assert abs(e1[0]) > 0.99 and abs(h[1]) > 0.99 and h[1] > 0


def _shared():
    env = os.environ.get("FACEDT_SHARED_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
    return root / "ict-facekit" / "ict_facekit.npz"


def test_ict_perturbed_ground_truth_pulled_back():
    path = _shared()
    if not path.exists():
        pytest.skip("shared data (ICT-FaceKit) not available")
    from facedt_usd.frame import canonical_frame
    from facedt_usd.raster import render

    d = np.load(path)
    mesh = FaceMesh(d["neutral"], d["face_vertex_counts"], d["face_vertex_indices"], name="/ICT")
    gt = d["landmarks68"].astype(np.int64)
    fr = canonical_frame(mesh.points)
    p = fr.to_canonical(mesh.points)
    mm = 10.0 / fr.scale  # canonical -> millimetres (ICT is in cm)
    names = [str(n) for n in d["component_names"]]
    comp = np.zeros(mesh.n_points, int)
    for i, (a, b) in enumerate(d["component_vertex_ranges"]):
        comp[a : b + 1] = i
    shells = [
        i
        for i, n in enumerate(names)
        if n.startswith(("Lacrimal", "EyeBlend", "EyeOcclusion", "Eyelashes"))
    ]
    tri = mesh.triangles[~np.isin(comp[mesh.triangles[:, 0]], shells)]
    vis = vertex_visibility(render(p, tri, 512), p)
    rng = np.random.default_rng(0)
    face = np.flatnonzero(comp == 0)
    members = [i for r in REGIONS.values() for i in r.members]
    ids = gt.copy()
    for i in members:
        dist = np.linalg.norm(p[face] - p[gt[i]], axis=1) * mm
        ids[i] = rng.choice(face[(dist > 2) & (dist < 5)])
    res = correct_eyes_mouth(mesh, p, ids, visible=vis)
    assert all(v.startswith("corrected") for v in res.reasons.values()), res.reasons
    before = np.linalg.norm(p[ids[members]] - p[gt[members]], axis=1) * mm
    after = np.linalg.norm(p[res.vertex_ids[members]] - p[gt[members]], axis=1) * mm
    assert after.mean() < 0.5 * before.mean()
    # outer eye corners and inner mouth corners land on ICT's own vertices' neighbourhood
    for lm in (36, 45, 60, 64):
        assert np.linalg.norm(p[res.vertex_ids[lm]] - p[gt[lm]]) * mm < 1.5
    # markers stay on the skin's connected piece (ICT sews the sockets on), never on a shell
    assert (mesh.components[res.vertex_ids[members]] == mesh.components[gt[36]]).all()
    assert not np.isin(comp[res.vertex_ids[members]], shells).any()


def _to_image(q):
    """Orthographic image of the synthetic face: 100 px per unit, rows downwards."""
    q = np.asarray(q, dtype=np.float64)
    return np.stack([100.0 * q[:, 0], -100.0 * q[:, 1]], axis=1)


def test_blend_pulls_points_along_their_arc_towards_the_detection():
    mesh = face_mesh()
    p = mesh.points
    ids = truth_ids(mesh)
    pca = correct_eyes_mouth(mesh, p, ids)
    cx, cy, rx, ry = HOLES["eye_right"]
    # the detector puts 37 (upper lid) near the low corner and slightly *below* the centre line:
    # the pull must move it towards x = cx - 0.8 rx yet keep it on the upper arc
    det = np.full((68, 2), np.nan)
    det[37] = _to_image(np.array([[cx - 0.8 * rx, cy - 0.01, 0.0]]))[0]
    xs = []
    for blend in (0.0, 0.5, 1.0):
        res = correct_eyes_mouth(mesh, p, ids, detected=det, to_image=_to_image, blend=blend)
        v = res.vertex_ids[37]
        assert v in res.loops["eye_right"] and p[v, 1] > cy
        xs.append(p[v, 0])
        # points without a detection keep the PCA placement
        assert res.vertex_ids[38] == pca.vertex_ids[38]
    assert xs[0] == p[pca.vertex_ids[37], 0]
    assert xs[0] > xs[1] > xs[2]
    assert abs(xs[2] - (cx - 0.8 * rx)) < 0.04


def test_blend_out_of_range_is_an_error():
    mesh = face_mesh()
    with pytest.raises(MeshError):
        correct_eyes_mouth(mesh, mesh.points, truth_ids(mesh), blend=1.5)


def _with_lash_strip(face):
    """The synthetic face plus a separate strip just in front of the right eye (like a shell
    of eyelashes): its rim is a rectangle as wide as the eye, centred on it, but taller."""
    cx, cy, rx, ry = HOLES["eye_right"]
    xs = np.linspace(cx - rx, cx + rx, 17)
    ys = np.array([cy - 0.075, cy + 0.075])
    x, y = np.meshgrid(xs, ys)
    z = 0.3 * (1 - 0.5 * x**2 - 0.5 * y**2) + 0.01
    strip = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    n = len(xs)
    a = np.arange(n - 1)
    tris = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    pts = np.concatenate([face.points, strip])
    all_tris = np.concatenate([face.triangles, tris + len(face.points)])
    return FaceMesh.from_triangles(pts, all_tris, name=face.name), len(face.points)


@pytest.mark.parametrize("fit_weight", [None, 0.0])
def test_detected_contour_picks_the_loop_that_follows_it(fit_weight):
    # None: the default weight (LandmarkConfig.correction_fit_weight); 0: without the fit term
    # the strip's rim would win
    kw = {} if fit_weight is None else {"fit_weight": fit_weight}
    face = face_mesh()
    truth = truth_ids(face)
    mesh, first_strip = _with_lash_strip(face)
    p = mesh.points
    ids = truth.copy()
    strip_ids = np.arange(first_strip, mesh.n_points)
    for lm in (36, 37, 38, 39):  # most of the eye's points lifted onto the strip
        ids[lm] = strip_ids[np.argmin(np.linalg.norm(p[strip_ids, :2] - p[truth[lm], :2], axis=1))]

    def to_image(q):
        return np.asarray(q)[:, :2] * [100.0, -100.0] + 200.0

    detected = np.full((68, 2), np.nan)
    detected[36:48] = to_image(p[truth[36:48]])
    detected[48:68] = to_image(p[truth[48:68]])
    comp = mesh.components
    strip_piece = comp[first_strip]
    # without the contour the loop is taken on the piece holding most points: the strip's rim
    blind = correct_eyes_mouth(mesh, p, ids, regions=("eye_right",))
    assert (comp[blind.loops["eye_right"]] == strip_piece).all()
    # with it, the hole whose rim follows the detected eye wins
    seen = correct_eyes_mouth(mesh, p, ids, regions=("eye_right",), detected=detected,
                              to_image=to_image, blend=0.7, **kw)
    loop = seen.loops["eye_right"]
    if fit_weight is not None:
        assert (comp[loop] == strip_piece).all()
        return
    assert (comp[loop] != strip_piece).all()
    err = np.linalg.norm(p[seen.vertex_ids[36:42]] - p[truth[36:42]], axis=1)
    assert err.max() < 0.03, err


def _ellipsoid(c, r, squash_y, n_lat=16, n_lon=32):
    """Closed UV ellipsoid (points, triangles) centred at ``c``, radius ``r`` (Y x squash_y),
    poles on the Z axis (its equator is a ring of ``n_lon`` vertices in the XY plane)."""
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, f = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(f), np.sin(t) * np.sin(f) * squash_y, np.cos(t)], -1)
    pts = np.concatenate([[[0, 0, 1]], ring.reshape(-1, 3), [[0, 0, -1]]]) * r + c
    tris = []
    k = n_lon
    for j in range(k):  # caps
        tris += [[0, 1 + (j + 1) % k, 1 + j]]
        last = 1 + (len(th) - 1) * k
        tris += [[len(pts) - 1, last + j, last + (j + 1) % k]]
    for i in range(len(th) - 1):
        for j in range(k):
            a, b = 1 + i * k + j, 1 + i * k + (j + 1) % k
            tris += [[a, b, b + k], [a, b + k, a + k]]
    return pts, np.array(tris)


def _with_ball(face, ball_p, ball_t):
    """(mesh, skin (n,) bool): the face plus an eyeball piece, the face's used vertices the
    skin."""
    mesh = FaceMesh.from_triangles(np.concatenate([face.points, ball_p]),
                                   np.concatenate([face.triangles, ball_t + face.n_points]),
                                   name=face.name)
    skin = np.zeros(mesh.n_points, bool)
    skin[:face.n_points] = face.used_vertices
    return mesh, skin


def test_a_closed_eyeball_stuck_on_a_closed_skin_offers_no_loop():
    """A cartoon eye: the skin sealed over the eye (its lid hidden in the front view by what
    stands in front of it), a closed eyeball stuck on in front of it. The eyeball's visible
    part ends where it enters the skin, at its outline (its surface turned away from the
    camera there); that edge follows the detected (eyeball) outline better than the lid does,
    but it is no rim of the eyeball: with the skin given, the lid wins and the eye's points stay
    on the skin."""
    cx, cy, rx, ry = HOLES["eye_right"]
    face = face_mesh(holes={k: v for k, v in HOLES.items() if k != "eye_right"})
    skin_z = 0.3 * (1 - 0.5 * cx**2 - 0.5 * cy**2)
    mesh, skin = _with_ball(face, *_ellipsoid(np.array([cx, cy, skin_z]), rx, 0.75))
    p = mesh.points
    n_skin = face.n_points
    # front-visible: the skin outside the lid (rx x ry) and the eyeball's front half
    lid = ((p[:, 0] - cx) / rx) ** 2 + ((p[:, 1] - cy) / ry) ** 2 <= 1.0
    visible = np.where(skin, ~lid, p[:, 2] > skin_z + 1e-9)
    visible[n_skin:] &= p[n_skin:, 2] > skin_z + 1e-9

    def to_image(q):
        return np.asarray(q)[:, :2] * [100.0, -100.0] + 200.0

    # the detector traced the eyeball's outline; its points lifted onto the eyeball's front,
    # but for one corner
    ang = np.radians([180, 120, 60, 0, -60, -120])  # iBUG 36-41 order round the eye
    outline = np.stack([cx + rx * np.cos(ang), cy + 0.75 * rx * np.sin(ang)], 1)
    detected = np.full((68, 2), np.nan)
    detected[36:42] = to_image(np.c_[outline, np.zeros(6)])
    ids = np.full(68, -1, np.int64)
    front = np.flatnonzero(visible & ~skin)  # the eyeball's front half
    for k, xy in enumerate(outline):  # lifted a little inside the outline
        goal = 0.9 * xy + 0.1 * np.array([cx, cy])
        ids[36 + k] = front[np.argmin(np.linalg.norm(p[front, :2] - goal, axis=1))]
    seen_skin = np.flatnonzero(visible & skin)  # the outer corner lifted just past it
    ids[39] = seen_skin[np.argmin(np.linalg.norm(p[seen_skin, :2] - [cx + rx, cy], axis=1))]
    kw = dict(visible=visible, regions=("eye_right",), detected=detected, to_image=to_image,
              blend=0.7)
    comp = mesh.components
    blind = correct_eyes_mouth(mesh, p, ids, **kw)
    assert (comp[blind.loops["eye_right"]] == comp[n_skin]).all()  # the eyeball's edge
    # with the skin given but every facing allowed, the eyeball's edge still wins
    anyway = correct_eyes_mouth(mesh, p, ids, skin=skin, closed_min_facing=0.0, **kw)
    assert (comp[anyway.loops["eye_right"]] == comp[n_skin]).all()
    res = correct_eyes_mouth(mesh, p, ids, skin=skin, **kw)
    loop = res.loops["eye_right"]
    assert skin[loop].all()  # the rim round the hidden lid
    assert np.linalg.norm(p[loop, :2].mean(0) - [cx, cy]) < 0.01
    assert abs(np.ptp(p[loop, 0]) - 2 * rx) < 0.06 and np.ptp(p[loop, 1]) < 3 * ry
    assert skin[res.vertex_ids[36:42]].all()
    # and a skin mask of the wrong size is an error naming the mesh
    with pytest.raises(MeshError, match="skin"):
        correct_eyes_mouth(mesh, p, ids, skin=skin[:-1], **kw)


def test_an_eyeball_seen_through_the_lid_opening_offers_its_edge_but_the_opening_wins():
    """The human case: an eyeball behind the skin's eye hole. Its visible part is the front cap
    framed by the opening, facing the camera, so the edge of it (the lid line on the eyeball) is
    a candidate loop with the skin given. But with every eye point lifted onto the eyeball (a
    detection too small for big eyes), the eye is corrected on the skin's own opening round
    it, not on the eyeball's edge, which is that opening sampled at the eyeball's vertices."""
    from facedt_usd.landmarks.correct import _loop_candidates

    cx, cy, rx, ry = HOLES["eye_right"]
    face = face_mesh()
    skin_z = 0.3 * (1 - 0.5 * cx**2 - 0.5 * cy**2)
    r = 2.5 * rx  # a big eyeball, its centre deep behind the opening
    mesh, skin = _with_ball(face, *_ellipsoid(np.array([cx, cy, skin_z - r]), r, 1.0,
                                              n_lat=48, n_lon=96))
    p = mesh.points
    n_skin = face.n_points
    opening = ((p[:, 0] - cx) / rx) ** 2 + ((p[:, 1] - cy) / ry) ** 2 < 1.0
    visible = skin.copy()
    visible[n_skin:] = opening[n_skin:] & (p[n_skin:, 2] > skin_z - r)  # the cap in the hole

    def to_image(q):
        return np.asarray(q)[:, :2] * [100.0, -100.0] + 200.0

    truth = truth_ids(face)
    detected = np.full((68, 2), np.nan)
    detected[36:42] = to_image(p[truth[36:42]])
    cap = np.flatnonzero(visible & ~skin)
    ids = np.full(68, -1, np.int64)
    for lm in range(36, 42):  # every eye point lifted onto the cap, a little inside the lid
        goal = 0.85 * p[truth[lm], :2] + 0.15 * np.array([cx, cy])
        ids[lm] = cap[np.argmin(np.linalg.norm(p[cap, :2] - goal, axis=1))]
    ball = mesh.components[n_skin]
    on_ball = [loop for loop, src in _loop_candidates(mesh, p, visible, skin)
               if src == "visible" and (mesh.components[loop] == ball).all()]
    assert on_ball  # the eyeball's edge is offered...
    res = correct_eyes_mouth(mesh, p, ids, visible=visible, regions=("eye_right",),
                             detected=detected, to_image=to_image, blend=0.7, skin=skin)
    assert res.reasons["eye_right"].startswith("corrected"), res.reasons
    loop = res.loops["eye_right"]
    assert (mesh.components[loop] == mesh.components[0]).all()  # ... the skin's opening wins
    assert np.linalg.norm(p[loop, :2].mean(0) - [cx, cy]) < 0.02
    # with no closed part's loop allowed (facing above 1) the eyeball offers none
    assert not [loop for loop, src in _loop_candidates(mesh, p, visible, skin, 1.01)
                if src == "visible" and (mesh.components[loop] == ball).all()]
    # without the skin named, the eye is corrected on the piece its points lie on, as before
    alone = correct_eyes_mouth(mesh, p, ids, visible=visible, regions=("eye_right",),
                               detected=detected, to_image=to_image, blend=0.7)
    assert (mesh.components[alone.loops["eye_right"]] == ball).all()


def test_rim_vertices_are_seen_and_covered_ones_are_not():
    """Every vertex of a coarse mesh with holes is seen, its rims too (the pixel centre nearest
    a rim vertex can fall in the hole); vertices behind a plate in front are not."""
    from facedt_usd.raster import render

    mesh = face_mesh(n=13)  # coarse: a few vertices across each hole
    p = mesh.points.copy()
    rim = np.unique(mesh.boundary_edges)
    vis = vertex_visibility(render(p, mesh.triangles, 512), p)
    assert vis[np.unique(mesh.triangles)].all()
    # a plate in front of the left half hides it
    plate = np.array([[-1.2, -1.2, 0.6], [0.0, -1.2, 0.6], [0.0, 1.2, 0.6], [-1.2, 1.2, 0.6]])
    pts = np.vstack([p, plate])
    tri = np.vstack([mesh.triangles, len(p) + np.array([[0, 1, 2], [0, 2, 3]])])
    vis = vertex_visibility(render(pts, tri, 512), pts)[:len(p)]
    behind = p[:, 0] < -0.05
    assert not vis[behind].any()
    assert vis[rim[p[rim, 0] > 0.05]].all() and vis[p[:, 0] > 0.05].all()


def test_a_crack_along_the_lid_is_not_taken_for_the_eye_opening():
    """A cut scan's crack: a thin slit along the upper lid of an open eye. It is as wide as
    the eye and near it, but encloses a sliver of the opening the landmarks outline, so the
    eye is left alone (its lid margins are not the slit's two sides); the eye's real hole is
    still taken, from the detected contour or from the landmarks' own vertices."""
    cx, cy, rx, ry = HOLES["eye_right"]
    slit = {"eye_right": (cx, cy + ry * 0.8, rx, 0.012)}
    for holes, taken in ((slit, False), ({"eye_right": HOLES["eye_right"]}, True)):
        mesh = face_mesh(n=161, holes=holes)
        ids = truth_ids(face_mesh(n=161))  # where the open eye's landmarks lie
        ids = np.where(np.isin(np.arange(68), REGIONS["eye_right"].centre_from), ids, -1)
        ids[mesh.used_vertices[np.maximum(ids, 0)] == 0] = -1
        for lm in np.flatnonzero(ids >= 0):  # onto the mesh's nearest used vertex
            ids[lm] = _nearest(mesh, face_mesh(n=161).points[ids[lm], :2])
        res = correct_eyes_mouth(mesh, mesh.points, ids, regions=("eye_right",))
        assert res.reasons["eye_right"].startswith("corrected") == taken, res.reasons
        if not taken:
            assert "crack" in res.reasons["eye_right"]
        to_image = (lambda q: q[:, :2] * [100.0, -100.0])  # noqa: E731
        det = np.full((68, 2), np.nan)
        det[ids >= 0] = to_image(mesh.points[ids[ids >= 0]])
        res = correct_eyes_mouth(mesh, mesh.points, ids, regions=("eye_right",), detected=det,
                                 to_image=to_image)
        assert res.reasons["eye_right"].startswith("corrected") == taken, res.reasons
