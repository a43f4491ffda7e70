"""Pieces worn on a face (facedt_usd/worn.py): what touches nothing of the face."""

import numpy as np

from facedt_usd.config import CorrespondenceConfig, TransferConfig
from facedt_usd.transfer import transfer_shapes
from facedt_usd.worn import eye_distance, worn_pieces
from tests.unit.test_pieces import EYE, assemble, face, grid, markers, octa_sphere, source_shapes


def _disc(centre, radius, z_half=0.005, n=24):
    """A closed thin disc (a lens) facing +Z: (points, triangles)."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.c_[radius * np.cos(a), radius * np.sin(a), np.zeros(n)]
    p = np.vstack([ring + [0, 0, z_half], ring - [0, 0, z_half], [[0, 0, z_half],
                                                                  [0, 0, -z_half]]]) + centre
    t = [[2 * n, j, (j + 1) % n] for j in range(n)]
    t += [[2 * n + 1, n + (j + 1) % n, n + j] for j in range(n)]
    t += [[j, n + j, n + (j + 1) % n] for j in range(n)] + [[j, n + (j + 1) % n, (j + 1) % n]
                                                           for j in range(n)]
    return p, np.array(t)


def _scene():
    """A skin sheet, an eyeball touching it, a pupil lying on the eyeball, a lens floating in
    front of the eye, a rim round the lens joined to an arm that rests on the skin, and a loose
    point. Returns (mesh, starts)."""
    skin = grid(21)
    e, et = octa_sphere(2)
    eye_c = np.array([0.4, 0.3, 0.3 - 0.15])  # the sheet is ~0.3 high there: it touches
    pupil = (0.1 * e * [1, 1, 0.2] + eye_c + [0, 0, 0.15], et)  # flat cap on the eyeball front
    lens = _disc(eye_c + [0, 0, 0.6], 0.2)
    rim = _disc(eye_c + [0, 0, 0.6], 0.22, z_half=0.02)
    arm = (0.02 * e + [0.62, 0.3, 0.3], et)  # from the rim's edge down to the sheet
    arm[0][:, 2] = np.interp(arm[0][:, 2], [0.28, 0.32], [0.05, 0.6 + 0.15])
    loose = (np.array([[0.0, 0.0, 5.0], [0.0, 0.1, 5.0], [0.1, 0.0, 5.0]]), np.zeros((0, 3), int))
    return assemble([skin, (0.15 * e + eye_c, et), pupil, lens, rim, arm, loose], "glasses")


def test_a_lens_and_its_rim_are_worn_the_eye_and_its_pupil_are_not():
    mesh, starts = _scene()
    comp = mesh.components
    piece = comp[np.array(starts[:6])]  # skin, eyeball, pupil, lens, rim, arm
    skin = np.zeros(int(comp.max()) + 1, dtype=bool)
    skin[piece[0]] = True
    worn = worn_pieces(mesh.points, mesh.triangles, comp, skin, 0.05, 0.05)
    assert worn[piece].tolist() == [False, False, False, True, True, False]
    assert worn.sum() == 2  # the loose points (no triangles) are never worn
    # the pupil lies on the eyeball: attached through it, not through the skin
    no_eye = mesh.triangles[mesh.triangle_components != piece[1]]
    assert worn_pieces(mesh.points, no_eye, comp, skin, 0.05, 0.05)[piece[2]]
    # a strip lying a little off the skin over its whole area (a brow card) is not worn
    assert not worn_pieces(mesh.points, mesh.triangles, comp, skin, 0.05, 0.7)[piece[3]]
    # a gap larger than the lens' distance to the rim and the eye: nothing is worn
    assert not worn_pieces(mesh.points, mesh.triangles, comp, skin, 1.0, 1.0).any()
    assert not worn_pieces(mesh.points, mesh.triangles, comp, skin, 0.0, 0.1).any()


def test_eye_distance_skips_missing_points():
    r = np.array([[0.0, 0.0], [1.0, 0.0], [np.nan, np.nan]])
    assert eye_distance(r, r + [3.0, 4.0]) == 5.0
    assert np.isnan(eye_distance(np.full((6, 2), np.nan), r))


def test_a_worn_target_piece_stays_still_and_takes_no_source_piece():
    src, ss = face((13,), 2, name="src")
    tgt, ts = face((13,), 2, name="tgt")
    offs = source_shapes(src, ss)
    lens = _disc(EYE + [0, 0, 0.8], 0.2)
    mesh, starts = assemble([(tgt.points, tgt.triangles), lens], "tgt")
    lens_ids = np.arange(starts[1], mesh.n_points)
    args = (src, mesh, markers(src, ss[1]), markers(mesh, ts[1]), offs, CorrespondenceConfig(),
            TransferConfig(sparse_tolerance=1e-7))
    plain = transfer_shapes(*args)
    worn = transfer_shapes(*args, worn=(np.zeros(0, int), lens_ids))
    rule = {p["piece"]: p for p in worn.pieces}[f"component@{starts[1]}"]
    assert rule["rule"] == "still" and rule["worn"] and rule["source_piece"] is None
    assert not worn.target_offsets[:, lens_ids].any()
    # without the flag the lens follows the skin (it moved in the skin bump shape), and the
    # eye is the same either way
    assert np.abs(plain.target_offsets[:, lens_ids]).max() > 0
    eye = np.arange(ts[1], ts[2])
    np.testing.assert_allclose(worn.target_offsets[:, eye], plain.target_offsets[:, eye])
