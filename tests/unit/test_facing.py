"""Never a wrong face: piece orientation, redrawing inward pieces, the view check."""

import numpy as np
import pytest

from facedt_usd.config import LandmarkConfig, RenderConfig
from facedt_usd.errors import LandmarkError
from facedt_usd.landmarks.facing import check_view, outward_triangles, piece_orientation
from facedt_usd.landmarks.locate import locate_landmarks
from facedt_usd.landmarks.refine import ring_search
from facedt_usd.mesh import FaceMesh
from facedt_usd.raster import render
from tests.bench.landmarks3d import sphere_mesh
from tests.unit.test_locate import BoxDetector, face_mesh

RC = RenderConfig(resolution=256)


def test_orientation_scores_outward_inward_and_double_sided():
    p, t = sphere_mesh(n=24)
    one = np.zeros(len(t), np.int64)
    assert piece_orientation(p, t, one)[0] == pytest.approx(1.0, abs=0.02)
    assert piece_orientation(p, t[:, ::-1], one)[0] == pytest.approx(-1.0, abs=0.02)
    both = np.concatenate([t, t[:, ::-1]])
    assert abs(piece_orientation(p, both, np.zeros(len(both), np.int64))[0]) < 1e-9
    # two pieces scored apart; only the inward one is redrawn
    p2 = np.concatenate([p, p + [5.0, 0, 0]])
    t2 = np.concatenate([t, t[:, ::-1] + len(p)])
    pieces = np.repeat([0, 1], len(t))
    out, flipped, scores = outward_triangles(p2, t2, pieces, 0.25)
    assert scores[0] > 0.9 and scores[1] < -0.9
    assert not flipped[: len(t)].any() and flipped[len(t):].all()
    np.testing.assert_array_equal(out[len(t):], t + len(p))


def test_a_shallow_mask_has_no_known_orientation():
    # the synthetic mask is nearly flat: its winding cannot be judged from its shape, so it is
    # never redrawn (the view check decides)
    mesh = face_mesh()
    score = piece_orientation(mesh.points, mesh.triangles, mesh.triangle_components)[0]
    assert 0 < score < 0.25


def _hollow(mesh):
    """The face seen from behind through its own surface: turned 180 deg, winding reversed."""
    turn = np.diag([-1.0, 1.0, -1.0])
    p = mesh.points @ turn
    return FaceMesh.from_triangles(p, mesh.triangles[:, ::-1], mesh.name), p


def test_a_hollow_face_is_refused_by_the_view_check_and_says_what_to_do():
    mesh, p = _hollow(face_mesh())
    cfg = LandmarkConfig(redraw_inward=False)
    with pytest.raises(LandmarkError) as err:
        locate_landmarks(mesh, p, BoxDetector(), cfg, RC)
    msg = str(err.value)
    assert "/Synth/Face" in msg and "refused because" in msg
    assert "seed points" in msg and "normals" in msg
    # the check off (to study the detector alone), the hollow face is accepted: mirrored
    res = locate_landmarks(mesh, p, BoxDetector(), LandmarkConfig(redraw_inward=False,
                                                                  check_views=False), RC)
    assert res.confidence > 0.5


def test_a_face_with_flipped_normals_is_redrawn_and_found_unmirrored():
    base = face_mesh()
    # a deeper mask (its winding is known from its shape): z bulges 0.6 instead of 0.3
    deep = base.with_points(base.points * [1.0, 1.0, 3.0])
    plain = locate_landmarks(deep, deep.points, BoxDetector(), LandmarkConfig(), RC)
    assert piece_orientation(deep.points, deep.triangles, deep.triangle_components)[0] > 0.25
    flipped = FaceMesh.from_triangles(deep.points, deep.triangles[:, ::-1], deep.name)
    res = locate_landmarks(flipped, flipped.points, BoxDetector(), LandmarkConfig(), RC)
    assert res.view == "+Z"
    np.testing.assert_array_equal(res.vertex_ids, plain.vertex_ids)
    # the shallow one is not redrawn: refused (its front is culled, its back is hollow)
    shallow = FaceMesh.from_triangles(base.points, base.triangles[:, ::-1], base.name)
    with pytest.raises(LandmarkError):
        locate_landmarks(shallow, shallow.points, BoxDetector(), LandmarkConfig(), RC)


def test_check_view_figures_on_the_outside_and_the_inside():
    mesh = face_mesh()
    det = BoxDetector()
    for pts, tris, outside in ((mesh.points, mesh.triangles, True),
                               (_hollow(mesh)[1], mesh.triangles[:, ::-1], False)):
        ras = render(pts, tris, resolution=256)
        d = det.detect(ras.image, ras.valid).points
        refined, _, found = ring_search(ras.face_id, d, 64)
        chk = check_view(ras, d, refined, found)
        assert chk.ok == outside, chk
        assert chk.figures["coverage"] > 0.9
        assert (chk.figures["bulge"] > 0) == outside
        if not outside:
            assert chk.failed == ("bulge",) and "hollow" in chk.reason


@pytest.mark.slow
def test_refusal_corpus_quick_has_no_wrong_face():
    """One held-out ICT head in every variant and a sphere (tests/bench/refusal_corpus.py)."""
    from tests.bench.landmarks3d import shared_data

    if not (shared_data() / "ict-facekit" / "ict_facekit.npz").is_file():
        pytest.skip("shared ICT data absent")
    from tests.bench.refusal_corpus import run

    rows = run(quick=True, verbose=False)
    assert len(rows) == 7
    wrong = [r[:2] for r in rows if r[1].startswith("WRONG")]
    assert not wrong, wrong
    verdicts = dict(r[:2] for r in rows)
    assert verdicts["ict-0 mirrored"] == "found" and verdicts["ict-0 inside"] == "found"
    assert verdicts["sphere as is"] == "refused"


def test_a_double_sided_face_seen_from_behind_is_refused_and_its_front_found():
    """The anime failure: skin open at the back, double-sided, turned away; a confident detector
    reads the face's inside from +Z. That view must lose to the true front (-Z)."""
    base = face_mesh()
    turn = np.diag([-1.0, 1.0, -1.0])
    p = base.points @ turn
    both = np.concatenate([base.triangles, base.triangles[:, ::-1]])
    mesh = FaceMesh.from_triangles(p, both, base.name)
    res = locate_landmarks(mesh, p, BoxDetector(), LandmarkConfig(), RC)
    first = res.views_tried[0]
    assert first["view"] == "+Z" and first["confidence"] > 0.5 and "hollow" in first["refused"]
    assert res.view.startswith("-Z")
    plain = locate_landmarks(base, base.points, BoxDetector(), LandmarkConfig(), RC)
    eye_r = base.points[res.vertex_ids[36:42]].mean(0)
    assert np.linalg.norm(eye_r - base.points[plain.vertex_ids[36:42]].mean(0)) < 0.05
    assert eye_r[0] < 0  # the subject's right eye, not swapped
