import numpy as np
import pytest

from facedt_usd.errors import MeshError, UsageError
from facedt_usd.frame import canonical_frame, parse_direction, rotation_to_canonical


def _rot_x(deg):
    a = np.radians(deg)
    m = np.eye(4)
    # USD row-vector convention: p_world = p @ M
    m[1:3, 1:3] = [[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]
    return m


def test_y_up_identity_frame_is_centred_and_scaled():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(50, 3)) * [3, 5, 1] + [10, 0, 0]
    f = canonical_frame(p)
    c = f.to_canonical(p)
    ext = c.max(0) - c.min(0)
    assert max(ext[0], ext[1]) == pytest.approx(2.0)
    assert np.allclose((c.max(0) + c.min(0))[:2] / 2, 0)
    assert np.allclose(f.to_local(c), p)


def test_blender_convention_z_up_front_minus_y():
    # a face looking along -Y in a Z-up stage: nose at -Y, top of head at +Z
    p = np.array([[0, -1.0, 0], [0, 0, 3.0], [1, 0, 0], [-1, 0, 0]])
    f = canonical_frame(p, up_axis="Z")
    c = f.to_canonical(p)
    assert c[0, 2] > 0.1          # nose towards the camera (+Z)
    assert c[1, 1] == c[:, 1].max()  # top is +Y
    assert c[2, 0] > 0            # +X stays on the right (right-handed, no mirror)


def test_rotated_parent_is_honoured():
    p = np.array([[0, 0, 1.0], [0, 2, 0], [1, 0, 0], [-1, 0, 0]])  # Y-up face looking +Z
    # a parent that rotates the asset +90 about X makes it Z-up, looking -Y
    f = canonical_frame(p, _rot_x(90), up_axis="Z")
    c = f.to_canonical(p)
    assert c[0, 2] == pytest.approx(c[:, 2].max())
    assert c[1, 1] == pytest.approx(c[:, 1].max())


def test_vectors_round_trip_and_scale():
    p = np.random.default_rng(1).normal(size=(20, 3))
    m = np.eye(4) * 0.01
    m[3, 3] = 1
    f = canonical_frame(p, m)
    v = np.random.default_rng(2).normal(size=(5, 3))
    assert np.allclose(f.vectors_to_local(f.vectors_to_canonical(v)), v)


def test_direction_parsing_and_errors():
    assert np.allclose(parse_direction("-y"), [0, -1, 0])
    assert np.allclose(parse_direction([0, 0, 2]), [0, 0, 1])
    with pytest.raises(UsageError):
        parse_direction("sideways")
    with pytest.raises(UsageError):
        rotation_to_canonical(np.array([0, 1, 0]), np.array([0, 2, 0]))
    with pytest.raises(MeshError, match="singular"):
        canonical_frame(np.eye(3), np.zeros((4, 4)), name="/X")
    with pytest.raises(UsageError):
        canonical_frame(np.eye(3), up_axis="X")


def test_frontal_turn_squares_up_a_face_turned_about_its_up_axis():
    """Eye points of a face turned 25° about +Y: the turn found is 25° and applying it puts the
    eye line on +X; a face seen from behind (eye line towards -X) or without eyes is not
    turned."""
    from facedt_usd.frame import frontal_turn, turned

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(200, 3)) * 0.2
    pts[:6] = [-0.4, 0.2, 0.1] + rng.normal(size=(6, 3)) * 0.02   # the subject's right eye
    pts[6:12] = [0.4, 0.2, 0.1] + rng.normal(size=(6, 3)) * 0.02  # the left eye
    ids = -np.ones(68, dtype=np.int64)
    ids[36:42], ids[42:48] = np.arange(6), np.arange(6, 12)
    e0 = pts[6:12].mean(0) - pts[:6].mean(0)
    flat = np.arctan2(e0[2], e0[0])
    a = np.radians(25.0)
    yaw = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    deg, rot = frontal_turn(pts @ yaw, ids)
    assert deg == pytest.approx(25.0 + np.degrees(flat), abs=1e-9)
    e = (pts @ yaw @ rot)[6:12].mean(0) - (pts @ yaw @ rot)[:6].mean(0)
    assert abs(e[2]) < 1e-12 and e[0] > 0 and np.allclose(rot @ rot.T, np.eye(3))
    back = ids.copy()
    back[36:42], back[42:48] = ids[42:48], ids[36:42]
    assert frontal_turn(pts, back) is None
    none = ids.copy()
    none[36:40] = -1
    assert frontal_turn(pts, none) is None
    frame = canonical_frame(pts)
    f2 = turned(frame, rot)
    np.testing.assert_allclose(f2.to_canonical(pts), frame.to_canonical(pts) @ rot, atol=1e-12)
