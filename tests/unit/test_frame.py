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
