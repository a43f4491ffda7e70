import numpy as np
import pytest

from facedt_usd.job import BlendShapeData, Inbetween
from facedt_usd.usd.evaluate import evaluate_points, shape_offsets_at, sub_shape_weights


def test_no_inbetweens_is_linear():
    assert sub_shape_weights(0.3, []) == [(-1, 0.3)]
    assert sub_shape_weights(-2.0, []) == [(-1, -2.0)]
    assert sub_shape_weights(0.0, []) == []


def test_inbetween_interpolation_and_extrapolation():
    # sub-shapes: rest@0, ib0@0.5, primary@1, ib1@1.5, ib2@-0.5
    ws = [0.5, 1.5, -0.5]
    assert sub_shape_weights(0.25, ws) == [(0, 0.5)]
    assert sub_shape_weights(0.75, ws) == [(0, 0.5), (-1, 0.5)]
    assert sub_shape_weights(1.25, ws) == [(-1, 0.5), (1, 0.5)]
    assert sub_shape_weights(-0.25, ws) == [(2, 0.5)]
    # beyond the last sub-shape: extrapolate the last segment
    assert sub_shape_weights(2.0, ws) == [(-1, -1.0), (1, 2.0)]
    assert sub_shape_weights(-1.0, ws) == [(2, 2.0)]


def test_shape_offsets_and_points():
    n = 4
    prim = np.ones((n, 3))
    half = np.zeros((n, 3))
    half[:, 0] = 2
    s = BlendShapeData("s", "/s", prim, inbetweens=(Inbetween("h", 0.5, half),))
    np.testing.assert_allclose(shape_offsets_at(s, 0.5), half)
    np.testing.assert_allclose(shape_offsets_at(s, 1.0), prim)
    np.testing.assert_allclose(shape_offsets_at(s, 0.75), 0.5 * half + 0.5 * prim)
    rest = np.zeros((n, 3))
    np.testing.assert_allclose(evaluate_points(rest, [s], [1.0]), prim)
    with pytest.raises(ValueError):
        evaluate_points(rest, [s], [1.0, 2.0])
