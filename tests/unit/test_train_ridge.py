"""Per-point-group ridge factor of the fine stages (train.ridge(groups=), --ridge-per-group)."""

import numpy as np
import pytest

from facedt_usd.landmarks.train import POINT_GROUPS, group_columns, ridge

FACTORS = [1e-3, 1e3]


def test_group_columns_cover_every_output_once():
    cols = group_columns()
    assert [len(c) for c in cols] == [2 * len(p) for p in POINT_GROUPS.values()]
    allc = np.concatenate(cols)
    assert np.array_equal(np.sort(allc), np.arange(136))
    eyes = cols[list(POINT_GROUPS).index("eyes")]
    assert eyes[0] == 72 and eyes[-1] == 95  # x of point 36 .. y of point 47


def _problem(n, d, seed=3):
    """Eyes: exact linear signal (wants little ridge); every other group: pure noise (wants a
    lot). X (n, d) float32, Y (n, 136) float32, val (n,) bool (every 10th row)."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)).astype(np.float32)
    Y = rng.normal(0, 3.0, (n, 136))
    eyes = group_columns()[list(POINT_GROUPS).index("eyes")]
    Y[:, eyes] = X @ rng.normal(size=(d, len(eyes))) + rng.normal(0, 0.01, (n, len(eyes)))
    return X, Y.astype(np.float32), np.arange(n) % 10 == 9, eyes


@pytest.mark.parametrize("n,d", [(500, 30), (40, 120)])  # primal and dual (n < d) systems
def test_each_group_gets_its_own_factor(n, d):
    X, Y, val, eyes = _problem(n, d)
    rest = np.setdiff1d(np.arange(136), eyes)
    grouped = ridge(X, Y, FACTORS, val=val, groups=group_columns())(X)
    small = ridge(X, Y, FACTORS[0])(X)  # single factor, refitted on all rows
    large = ridge(X, Y, FACTORS[1])(X)
    np.testing.assert_allclose(grouped[:, eyes], small[:, eyes], rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(grouped[:, rest], large[:, rest], rtol=1e-3, atol=1e-3)
    # one factor for the whole output cannot do both: it is worse on one of the two groups
    whole = ridge(X, Y, FACTORS, val=val)(X)
    assert (np.abs(whole[:, eyes] - small[:, eyes]).max() > 0.1
            or np.abs(whole[:, rest] - large[:, rest]).max() > 0.1)


def test_groups_agreeing_reproduce_the_single_factor_choice():
    X, Y, val, _ = _problem(500, 30)
    Y = (X @ np.random.default_rng(5).normal(size=(30, 136))).astype(np.float32)
    a = ridge(X, Y, FACTORS, val=val)
    b = ridge(X, Y, FACTORS, val=val, groups=group_columns())
    np.testing.assert_allclose(b(X), a(X), rtol=1e-4, atol=1e-4)
