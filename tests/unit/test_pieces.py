"""Faces made of several pieces: split, weld, match, rigid pieces, transfer_shapes."""

import numpy as np
import pytest

from facedt_usd.config import CorrespondenceConfig, TransferConfig
from facedt_usd.errors import CorrespondenceError
from facedt_usd.mesh import FaceMesh
from facedt_usd.transfer import kabsch, split_pieces, transfer_shapes
from tests.conftest import subdivided_sphere


def grid(n, m=None, scale=(1.0, 1.0, 1.0)):
    m = m or n
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, m))
    x, y = x.ravel(), y.ravel()
    p = np.c_[x, y, 0.3 * np.exp(-1.5 * (x ** 2 + y ** 2))] * scale
    t = []
    for i in range(m - 1):
        for j in range(n - 1):
            a = i * n + j
            t += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return p, np.array(t)


def octa_sphere(level):
    """Unit sphere from a subdivided octahedron: (points, triangles)."""
    v = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    f = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    return subdivided_sphere(v, f, level)


def assemble(parts, name):
    pts, tris, starts = [], [], []
    off = 0
    for p, t in parts:
        starts.append(off)
        pts.append(p)
        tris.append(t + off)
        off += len(p)
    return FaceMesh.from_triangles(np.vstack(pts), np.vstack(tris), name=name), starts


def rot_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])


EYE = np.array([0.4, 0.3, -0.3])
TOOTH = np.array([-0.4, -0.5, -0.2])


def face(n_grid, eye_level, scale=(1.0, 1.0, 1.0), extra=False, name="face"):
    s = np.asarray(scale)
    g = grid(*n_grid, scale=s)
    e, et = octa_sphere(eye_level)
    parts = [g, (0.15 * e + EYE * s, et), (0.1 * e + TOOTH * s, et)]
    if extra:
        parts.append((0.05 * e + np.array([0.0, 0.0, -0.6]) * s, et))
    return assemble(parts, name)


def markers(mesh, n_skin, scale=(1.0, 1.0, 1.0)):
    probes = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [0, 0], [0.5, 0], [0, 0.5],
                       [-0.5, -0.5]]) * np.asarray(scale)[:2]
    p = mesh.points[:n_skin, :2]
    return np.array([int(np.argmin(np.linalg.norm(p - q, axis=1))) for q in probes])


def source_shapes(mesh, starts):
    """(3, n, 3): eye rotates 20° about its centre, skin bump, tooth translates."""
    n = mesh.n_points
    out = np.zeros((3, n, 3))
    eye = np.arange(starts[1], starts[2])
    pe = mesh.points[eye]
    out[0, eye] = (pe - EYE) @ rot_y(20) + EYE - pe
    p = mesh.points[: starts[1]]
    r2 = (p[:, 0] + 0.2) ** 2 + p[:, 1] ** 2
    out[1, : starts[1], 2] = 0.1 * np.clip(1 - r2 / 0.25, 0, None) ** 2
    tooth = np.arange(starts[2], starts[3] if len(starts) > 3 else n)
    out[2, tooth] = [0.0, -0.05, 0.02]
    return out


def test_split_pieces_finds_skin_and_welds_seams():
    m, starts = face((10,), 1)
    sk = split_pieces(m, markers(m, starts[1]))
    assert sk.skin.n_points == starts[1]
    assert [o[0] for o in sk.others] == starts[1:]
    # cut the grid into two halves with duplicated seam vertices: both halves are skin
    p, t = grid(10)
    left = t[p[t].mean(1)[:, 0] < 0]
    right = t[p[t].mean(1)[:, 0] >= 0]
    seam = np.unique(right)
    dup = np.full(len(p), -1)
    dup[seam] = len(p) + np.arange(len(seam))
    pts = np.r_[p, p[seam]]
    cut = FaceMesh.from_triangles(pts, np.r_[left, dup[right]], name="cut")
    assert np.unique(cut.components[cut.used_vertices]).size == 2
    left_markers = np.array([0, 1, 10, 11, 20])
    sk = split_pieces(cut, left_markers)
    assert sk.skin.n_points == len(p) and sk.others == []
    assert sk.skin_index[len(p):].min() >= 0
    with pytest.raises(CorrespondenceError):
        split_pieces(cut, np.array([-1, -1]))


def test_kabsch_recovers_rotation_about_centre():
    rng = np.random.default_rng(4)
    rest = rng.normal(size=(50, 3))
    r_true = rot_y(33)
    c = rest.mean(0)
    moved = (rest - c) @ r_true + c + [0.1, 0.2, 0.3]
    r, t, res = kabsch(rest, moved)
    np.testing.assert_allclose(r, r_true, atol=1e-12)
    np.testing.assert_allclose(t, [0.1, 0.2, 0.3], atol=1e-12)
    assert res < 1e-12


def test_face_onto_itself_returns_its_shapes():
    m, starts = face((12,), 2)
    mk = markers(m, starts[1])
    offs = source_shapes(m, starts)
    out = transfer_shapes(m, m, mk, mk, offs, CorrespondenceConfig())
    assert np.abs(out.target_offsets - offs).max() < 1e-6 * m.face_size
    assert [p["rule"] for p in out.pieces] == ["transfer", "rigid", "rigid"]
    assert out.target_offsets.dtype == np.float64
    # the closest source vertex covers every target vertex in whole-mesh numbering: each skin
    # vertex finds itself, the pieces off the skin say -1
    assert out.closest_source_vertex.shape == (m.n_points,)
    skin = np.arange(starts[1])
    np.testing.assert_array_equal(out.closest_source_vertex[skin], skin)
    assert (out.closest_source_vertex[starts[1]:] == -1).all()
    assert (out.closest_distance[starts[1]:] == -1).all()
    assert out.closest_distance[skin].max() < 1e-6 * m.face_size


def test_rigid_pieces_follow_source_rotation_on_other_topology():
    src, ss = face((13,), 2, name="src")
    scale = (1.15, 0.9, 1.05)
    tgt, ts = face((17, 15), 1, scale=scale, extra=True, name="tgt")
    offs = source_shapes(src, ss)
    out = transfer_shapes(src, tgt, markers(src, ss[1]), markers(tgt, ts[1], scale), offs,
                          CorrespondenceConfig(), TransferConfig(sparse_tolerance=1e-7))
    rules = {p["piece"]: p for p in out.pieces}
    eye = rules[f"component@{ts[1]}"]
    assert eye["rule"] == "rigid" and eye["source_piece"] == f"component@{ss[1]}"
    assert rules[f"component@{ts[2]}"]["source_piece"] == f"component@{ss[2]}"
    extra = rules[f"component@{ts[3]}"]
    assert extra["source_piece"] is None and extra["rule"] == "follow_skin"
    ids = np.arange(ts[1], ts[2])
    rest = tgt.points[ids]
    r, t, res = kabsch(rest, rest + out.target_offsets[0, ids])
    np.testing.assert_allclose(r, rot_y(20), atol=1e-9)  # same rotation
    assert np.linalg.norm(t) < 1e-9 and res < 1e-9  # about the target eye's own centre
    # the eye-only shape leaves the skin exactly at rest; the tooth shape translates the tooth
    assert np.abs(out.target_offsets[0, : ts[1]]).max() == 0.0
    tooth = np.arange(ts[2], ts[3])
    np.testing.assert_allclose(out.target_offsets[2, tooth], np.tile([0, -0.05, 0.02],
                                                                     (len(tooth), 1)))
    # the skin bump transfers (non-zero near the bump, zero at the far corner)
    bump = np.linalg.norm(out.target_offsets[1, : ts[1]], axis=1)
    assert bump.max() > 0.05 and bump[0] == 0.0
    assert out.timings["correspondence_s"] > 0 and len(out.timings["solve_s_per_shape"]) == 3


def test_transfer_shapes_rejects_bad_input():
    m, starts = face((8,), 1)
    mk = markers(m, starts[1])
    with pytest.raises(CorrespondenceError):
        transfer_shapes(m, m, mk, mk, np.zeros((1, 5, 3)))
    with pytest.raises(CorrespondenceError):
        transfer_shapes(m, m, mk[:3], mk[:3], np.zeros((1, m.n_points, 3)))


def test_pieces_named_alike_are_matched_by_name():
    src, ss = face((13,), 2, name="src")
    tgt, ts = face((13,), 1, extra=True, name="tgt")
    offs = source_shapes(src, ss)
    s_lab = np.full(src.n_points, None, dtype=object)
    s_lab[ss[1]:ss[2]], s_lab[ss[2]:] = "Eye", "TOOTH"
    t_lab = np.full(tgt.n_points, None, dtype=object)
    t_lab[ts[1]:ts[2]], t_lab[ts[2]:ts[3]], t_lab[ts[3]:] = "eye", "Tongue", "Tooth"
    sm, tm = markers(src, ss[1]), markers(tgt, ts[1])
    tcfg = TransferConfig(sparse_tolerance=1e-7)
    out = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(), tcfg,
                          source_labels=s_lab, target_labels=t_lab)
    rules = {p["piece"]: p for p in out.pieces}
    eye, real_tooth, named_tooth = (rules[f"component@{ts[k]}"] for k in (1, 2, 3))
    assert eye["source_piece"] == f"component@{ss[1]}" and eye["matched_by"] == "name"
    # "Tooth" is matched by its name although it is small and far from the source tooth...
    assert named_tooth["source_piece"] == f"component@{ss[2]}"
    assert named_tooth["matched_by"] == "name" and named_tooth["rule"] == "rigid"
    ids = np.arange(ts[3], tgt.n_points)
    np.testing.assert_allclose(out.target_offsets[2, ids], np.tile([0, -0.05, 0.02],
                                                                   (len(ids), 1)), atol=1e-12)
    # ... and "Tongue", whose name the source lacks, finds no unnamed source piece left
    assert real_tooth["source_piece"] is None and real_tooth["rule"] == "follow_skin"
    # without names the position rule pairs the real tooth with the source tooth
    plain = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(), tcfg)
    rules = {p["piece"]: p for p in plain.pieces}
    assert rules[f"component@{ts[2]}"]["source_piece"] == f"component@{ss[2]}"
    assert rules[f"component@{ts[2]}"]["matched_by"] == "position"
    assert rules[f"component@{ts[3]}"]["source_piece"] is None


def test_rigid_piece_turns_about_the_source_pivot_not_its_own_centre():
    """A jaw piece hinged far behind it: the target piece (another sampling of it, so its
    centroid differs) turns about the hinge carried over, not about its own centre; an eye
    turning about its own centre keeps turning about the target eye's centre."""
    from scipy.spatial.transform import Rotation

    from facedt_usd.transfer.pieces import move_piece

    rng = np.random.default_rng(4)
    jaw = rng.normal(size=(400, 3)) * [0.6, 0.1, 0.3] + [0.0, -1.0, 0.5]
    hinge = np.array([0.0, -0.6, -2.0])
    rot = Rotation.from_euler("x", [[12.0], [25.0]], degrees=True).as_matrix()  # (2, 3, 3)
    moved = np.einsum("pi,sji->spj", jaw - hinge, rot) + hinge  # column rotation about hinge
    offs = moved - jaw
    tgt = jaw[jaw[:, 0] > -0.2]  # the target's jaw: a part of it, centroid elsewhere
    want = np.einsum("pi,sji->spj", tgt - hinge, rot) + hinge - tgt
    got, rule, _ = move_piece(jaw, offs, tgt, 0.02, lambda p: p)
    assert rule == "rigid"
    assert np.abs(got - want).max() < 1e-9
    # an eye: the pivot is its centre; a target eye elsewhere and larger turns about its own
    eye = rng.normal(size=(300, 3)) * 0.1
    eye -= eye.mean(0)
    turn = np.einsum("pi,ji->pj", eye, rot[0])[None] - eye
    teye = 1.5 * eye[:200] + [3.0, 0.0, 0.0]
    got, _, _ = move_piece(eye, turn, teye, 0.02, lambda p: p + 100.0)
    c = teye.mean(0)
    np.testing.assert_allclose(got[0], (teye - c) @ rot[0].T + c - teye, atol=1e-9)


def _closed_mouth():
    """Two square sheets meeting at y = 0 with coincident vertices (an upper gum facing down,
    a lower gum facing up, as one piece): (points (2m, 3), triangles (t, 3), lower (2m,) bool)."""
    g = np.stack(np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5)), -1).reshape(-1, 2)
    sheet = np.c_[g[:, 0], np.zeros(len(g)), g[:, 1]]
    quads = [(i * 5 + j, i * 5 + j + 1, (i + 1) * 5 + j + 1, (i + 1) * 5 + j)
             for i in range(4) for j in range(4)]
    up = np.array([(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads])
    down = up[:, ::-1] + len(sheet)  # the other sheet wound the other way: normal -Y
    pts = np.vstack([sheet, sheet])
    lower = np.r_[np.ones(len(sheet), bool), np.zeros(len(sheet), bool)]
    return pts, np.vstack([up, down]), lower


def test_a_deforming_piece_keeps_coincident_vertices_apart():
    """The lower gum opens away from the upper one (the piece deforms: rigid + residual).
    Every target vertex takes the motion of the gum it lies on, though both gums' vertices
    coincide at rest: the same vertex for the same mesh, the same-facing triangle for another
    numbering (the nearest vertex took either copy)."""
    from facedt_usd.transfer.pieces import move_piece, piece_triangles

    pts, tris, lower = _closed_mouth()
    offs = np.zeros((1, len(pts), 3))
    offs[0, lower, 1] = -0.5 * (1.0 + pts[lower, 0])  # the lower gum drops, more at the back
    got, rule, _ = move_piece(pts, offs, pts, 0.02, None, tris, tris)
    assert rule == "rigid+residual"
    np.testing.assert_allclose(got, offs, atol=1e-9)
    # the target numbered otherwise (vertex order reversed): found through the facing
    order = np.arange(len(pts))[::-1]
    inv = np.argsort(order)
    got2, _, _ = move_piece(pts, offs, pts[order], 0.02, None, tris, inv[tris])
    np.testing.assert_allclose(got2, offs[:, order], atol=1e-9)
    # piece_triangles renumbers the triangles of a subset in the subset's order
    ids = np.flatnonzero(lower)[::-1]
    sub = piece_triangles(tris, ids)
    assert len(sub) == 32 and sub.max() == len(ids) - 1
    np.testing.assert_array_equal(ids[sub], tris[:32])


def test_piece_triangles_by_component_are_the_whole_scan():
    """driver._PieceTriangles scans a piece's own components: the same rows, same order."""
    from facedt_usd.mesh import FaceMesh
    from facedt_usd.transfer.driver import _PieceTriangles
    from facedt_usd.transfer.pieces import piece_triangles

    rng = np.random.default_rng(3)
    blocks, tris, n = [], [], 0
    for k in range(4):  # four separate fans, one a single triangle
        m = 3 if k == 2 else 6
        blocks.append(rng.normal(size=(m, 3)) + 5 * k)
        tris += [[n, n + i, n + i + 1] for i in range(1, m - 1)]
        n += m
    mesh = FaceMesh.from_triangles(np.vstack(blocks), np.asarray(tris))
    by = _PieceTriangles(mesh)
    c = mesh.components
    for ids in (np.flatnonzero(c == c[0]), np.flatnonzero(c == c[6])[::-1],
                np.r_[np.flatnonzero(c == c[12]), np.flatnonzero(c == c[15])]):
        want = piece_triangles(mesh.triangles, ids)
        got = by.of(ids)
        assert len(want) and np.array_equal(got, want)


def _jaw_rows(per_tooth, e, et):
    """Upper and lower tooth rows behind the grid face: six small spheres each (``per_tooth``)
    or one ellipsoid per row; (parts, (upper rows' start, lower rows' start) in parts)."""
    if per_tooth:
        up = [(0.05 * e + [x, -0.45, -0.25], et) for x in np.linspace(-0.25, 0.25, 6)]
        lo = [(0.05 * e + [x, -0.6, -0.25], et) for x in np.linspace(-0.25, 0.25, 6)]
        return up + lo
    return [(e * [0.3, 0.05, 0.05] + [0.0, -0.45, -0.25], et),
            (e * [0.3, 0.05, 0.05] + [0.0, -0.6, -0.25], et)]


JAW_HINGE = np.array([0.0, -0.3, -1.2])


def _jaw_pair(source_per_tooth, n_shapes):
    """(src, ss, tgt, ts, rotation, offsets (n_shapes, n, 3)): the grid faces with their tooth
    rows, the source's lower row (its last pieces) turning 15° about JAW_HINGE in shape 0."""
    from scipy.spatial.transform import Rotation

    e, et = octa_sphere(1)
    src, ss = assemble([grid(13)] + _jaw_rows(source_per_tooth, e, et), "src")
    tgt, ts = assemble([grid(15, 14)] + _jaw_rows(not source_per_tooth, e, et), "tgt")
    rot = Rotation.from_euler("x", 15.0, degrees=True).as_matrix()
    offs = np.zeros((n_shapes, src.n_points, 3))
    lower = np.arange(ss[7] if source_per_tooth else ss[2], src.n_points)
    p = src.points[lower]
    offs[0, lower] = (p - JAW_HINGE) @ rot.T + JAW_HINGE - p
    return src, ss, tgt, ts, rot, offs


def test_one_piece_per_jaw_moves_with_the_source_teeth_that_move_as_one():
    """The source has a mesh per tooth (ICT), the target one per jaw (MakeHuman): each target
    jaw is matched to the source teeth that move as one rigid body (upper: still, lower:
    turning about a hinge behind them) and moves rigidly with them, instead of following
    the skin."""
    src, ss, tgt, ts, rot, offs = _jaw_pair(True, 2)  # the jaw turns in shape 0
    skin = src.points[: ss[1]]  # and the skin above it bulges in the other shape
    offs[1, : ss[1], 2] = 0.05 * np.exp(-4 * (skin[:, 0] ** 2 + skin[:, 1] ** 2))
    sm, tm = markers(src, ss[1]), markers(tgt, ts[1])
    tcfg = TransferConfig(sparse_tolerance=1e-7)
    out = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(), tcfg)
    rules = {q["piece"]: q for q in out.pieces}
    up, lo = rules[f"component@{ts[1]}"], rules[f"component@{ts[2]}"]
    assert up["matched_by"] == lo["matched_by"] == "group" and up["rule"] == lo["rule"] == "rigid"
    assert up["source_group"] == [f"component@{s}" for s in ss[1:7]]
    assert lo["source_group"] == [f"component@{s}" for s in ss[7:]]
    ids_u, ids_l = np.arange(ts[1], ts[2]), np.arange(ts[2], tgt.n_points)
    assert np.abs(out.target_offsets[:, ids_u]).max() == 0.0  # the upper jaw stays still
    assert np.abs(out.target_offsets[1, ids_l]).max() == 0.0  # in the skin-only shape too
    r, t, res = kabsch(tgt.points[ids_l], tgt.points[ids_l] + out.target_offsets[0, ids_l])
    np.testing.assert_allclose(r, rot.T, atol=1e-9)  # row-vector convention of kabsch
    assert res < 1e-9
    # pieces farther apart than the group gap are not grouped: the jaws follow the skin
    apart = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(),
                            TransferConfig(sparse_tolerance=1e-7, piece_group_gap=0.0))
    assert {q["rule"] for q in apart.pieces[1:]} == {"follow_skin"}


def test_comoving_groups_split_pieces_that_part_in_some_shape():
    from facedt_usd.transfer.pieces import comoving_groups

    e, et = octa_sphere(1)
    parts = [(0.05 * e + [x, 0.0, 0.0], et) for x in (0.0, 0.1, 0.2, 0.3)]
    mesh, starts = assemble(parts, "row")
    others = [np.arange(s, s + len(e)) for s in starts]
    offs = np.zeros((2, mesh.n_points, 3))
    offs[0, others[2]] = [0.0, 0.01, 0.0]  # the third leaves the row in one shape
    offs[0, others[3]] = [0.0, 0.01, 0.0]  # with the fourth
    assert comoving_groups(mesh.points, others, offs, 0.02, 0.005) == [[0, 1], [2, 3]]
    assert comoving_groups(mesh.points, others, offs[:0], 0.02, 0.005) == []  # no evidence
    assert comoving_groups(mesh.points, others, offs, 0.0, 0.005) == []


def test_a_target_piece_standing_for_part_of_a_deforming_source_piece_moves_with_that_part():
    """ICT's gums and tongue are one piece: the upper gums stay still while the rest turns
    with the jaw. A target tongue alone (a part of it, sampled differently) turns with the
    jaw about the hinge carried over, not with the best fit of the whole piece."""
    from scipy.spatial.transform import Rotation

    from facedt_usd.transfer.pieces import move_piece, part_share

    rng = np.random.default_rng(7)
    gums = rng.uniform(-1, 1, size=(600, 3)) * [0.5, 0.03, 0.3] + [0.0, -0.1, 0.3]
    tongue = rng.uniform(-1, 1, size=(600, 3)) * [0.3, 0.05, 0.4] + [0.0, -0.7, 0.2]
    piece = np.vstack([gums, tongue])
    hinge = np.array([0.0, -0.3, -1.5])
    rot = Rotation.from_euler("x", [[0.0], [20.0]], degrees=True).as_matrix()
    offs = np.zeros((2, len(piece), 3))
    offs[:, 600:] = np.einsum("pi,sji->spj", tongue - hinge, rot) + hinge - tongue
    target = tongue[::3]
    assert part_share(piece, target) < 0.8
    got, rule, rel = move_piece(piece, offs, target, 0.02, lambda p: p, part_below=0.8)
    want = np.einsum("pi,sji->spj", target - hinge, rot) + hinge - target
    assert rule == "part" and rel > 0.02
    assert np.abs(got - want).max() < 1e-9
    # the whole piece's best fit (the rule before) turns the tongue by a fraction of the jaw
    whole, rule, _ = move_piece(piece, offs, target, 0.02, lambda p: p, part_below=0.0)
    assert rule == "rigid+residual" and np.abs(whole - want).max() > 0.05
    # a target that is the whole piece stays with the whole rule
    assert part_share(piece, piece[::2]) > 0.95
    _, rule, _ = move_piece(piece, offs, piece[::2], 0.02, lambda p: p, part_below=0.8)
    assert rule == "rigid+residual"


def test_a_mesh_per_tooth_moves_with_the_source_jaw_it_lies_in():
    """The other way round: the source has one mesh per jaw (MakeHuman), the target one per
    tooth (ICT). Each target tooth lies inside one source jaw and moves rigidly with it, about
    the jaw's hinge carried over (several target pieces on one source piece)."""
    src, ss, tgt, ts, rot, offs = _jaw_pair(False, 1)
    hinge = JAW_HINGE
    out = transfer_shapes(src, tgt, markers(src, ss[1]), markers(tgt, ts[1]), offs,
                          CorrespondenceConfig(), TransferConfig(sparse_tolerance=1e-7))
    rules = {q["piece"]: q for q in out.pieces}
    for k in range(1, 13):
        tooth = rules[f"component@{ts[k]}"]
        assert tooth["matched_by"] == "inside" and tooth["rule"] == "rigid"
        assert tooth["source_piece"] == f"component@{ss[1] if k <= 6 else ss[2]}"
    upper = np.arange(ts[1], ts[7])
    assert np.abs(out.target_offsets[0, upper]).max() == 0.0
    low = np.arange(ts[7], tgt.n_points)
    q = tgt.points[low]
    r, _, res = kabsch(q, q + out.target_offsets[0, low])
    np.testing.assert_allclose(r, rot.T, atol=1e-9)  # the jaw's turn, as one body
    assert res < 1e-9
    want = (q - hinge) @ rot.T + hinge - q  # about the hinge carried by the fit
    assert np.abs(out.target_offsets[0, low] - want).max() < 0.06 * np.abs(want).max()


def test_shapes_that_never_move_the_skin_transfer():
    """A source whose shapes move only its pieces (the jaw, not the skin): every target skin
    vertex is held still, nothing is left to solve, and the skin gets exact zeros (the solver
    used to fail on the empty system)."""
    e, et = octa_sphere(1)
    src, ss = assemble([grid(13)] + _jaw_rows(True, e, et), "src")
    tgt, ts = assemble([grid(15, 14)] + _jaw_rows(False, e, et), "tgt")
    offs = np.zeros((1, src.n_points, 3))
    offs[0, ss[7]:, 1] = -0.05  # the lower teeth drop
    out = transfer_shapes(src, tgt, markers(src, ss[1]), markers(tgt, ts[1]), offs,
                          CorrespondenceConfig(), TransferConfig(sparse_tolerance=1e-7))
    assert np.abs(out.target_offsets[0, : ts[1]]).max() == 0.0
    np.testing.assert_allclose(out.target_offsets[0, ts[2]:], [[0.0, -0.05, 0.0]] * (
        tgt.n_points - ts[2]), atol=1e-12)


def test_a_lash_mesh_follows_its_lid_rather_than_a_piece_near_it():
    """A separate eyelash mesh (named so) lies where a source piece lies (ICT's lacrimal strip,
    or its eyeball): matched by position it stood still while the lid closed over it; it grows
    on the skin, so it follows the skin (``matched_by: hair``) unless the source has a
    namesake or the name parts are turned off."""
    src, ss = face((13,), 2, name="src")
    tgt, ts = face((13,), 1, name="tgt")
    offs = source_shapes(src, ss)
    t_lab = np.full(tgt.n_points, None, dtype=object)
    t_lab[ts[1]:ts[2]] = "EyeLashes_L"  # where the source's eye is
    sm, tm = markers(src, ss[1]), markers(tgt, ts[1])
    out = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(),
                          TransferConfig(sparse_tolerance=1e-7), target_labels=t_lab)
    lash = {q["piece"]: q for q in out.pieces}[f"component@{ts[1]}"]
    assert lash["matched_by"] == "hair" and lash["rule"] == "follow_skin"
    off = TransferConfig(sparse_tolerance=1e-7, skin_hair_names="")
    out = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(), off, target_labels=t_lab)
    lash = {q["piece"]: q for q in out.pieces}[f"component@{ts[1]}"]
    assert lash["matched_by"] == "position" and lash["source_piece"] == f"component@{ss[1]}"
    # a piece of the skin's own prim is not told by the prim's name
    same = np.full(tgt.n_points, "HairyHead", dtype=object)
    out = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(),
                          TransferConfig(sparse_tolerance=1e-7), target_labels=same)
    assert {q["piece"]: q for q in out.pieces}[f"component@{ts[1]}"]["matched_by"] == "position"


def _skin_z(x, y):
    return 0.3 * np.exp(-1.5 * (x ** 2 + y ** 2))  # grid()'s surface


def test_a_strip_lying_on_the_skin_follows_it_rather_than_a_piece_under_it():
    """An unnamed strip lying on the skin (a lash line of a one-mesh anime face, a nose stuck on
    a muzzle) right over a source piece under the skin (an eyeball, a tooth): the position rule
    gave it that piece, so it turned with the eye while the skin round it moved otherwise; it
    lies nearest to the source's skin, so it follows the skin (transfer.piece_on_skin)."""
    e, et = octa_sphere(2)
    c = np.array([0.3, 0.2, _skin_z(0.3, 0.2) - 0.17])  # just under the skin
    # (a skin as fine as the pieces: the shares count nearest vertices)
    src, ss = assemble([grid(41), (0.15 * e + c, et), (0.1 * e + TOOTH, et)], "src")
    xs = np.linspace(0.15, 0.45, 9)
    strip = np.array([[x, 0.2 + d, _skin_z(x, 0.2 + d) + 0.005] for x in xs for d in (0, 0.03)])
    st = np.array([[2 * k, 2 * k + 1, 2 * k + 3] for k in range(8)]
                  + [[2 * k, 2 * k + 3, 2 * k + 2] for k in range(8)])
    tgt, ts = assemble([grid(41), (strip, st), (0.1 * e + TOOTH, et)], "tgt")
    offs = np.zeros((1, src.n_points, 3))
    eye = np.arange(ss[1], ss[2])
    offs[0, eye] = (src.points[eye] - c) @ rot_y(20) + c - src.points[eye]  # the eye turns
    p = src.points[:ss[1]]
    offs[0, :ss[1], 1] = 0.05 * np.exp(-((p[:, 0] - 0.3) ** 2 + (p[:, 1] - 0.2) ** 2) / 0.05)
    sm, tm = markers(src, ss[1]), markers(tgt, ts[1])
    cfg = TransferConfig(sparse_tolerance=1e-7)
    off = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(),
                          TransferConfig(sparse_tolerance=1e-7, piece_on_skin=0.0))
    before = {q["piece"]: q for q in off.pieces}[f"component@{ts[1]}"]
    assert before["matched_by"] == "position" and before["rule"] == "rigid"  # the old fault
    out = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(), cfg)
    q = {q["piece"]: q for q in out.pieces}[f"component@{ts[1]}"]
    assert q["matched_by"] is None and q["rule"] == "follow_skin", q
    ids = np.arange(ts[1], ts[2])
    # it moves up with the skin under it (the bump), not round the eye's centre
    assert out.target_offsets[0, ids, 1].mean() > 0.02
    assert np.abs(out.target_offsets[0, ids, 0]).max() < 0.01


def test_face_subset_names_tell_hair_but_do_not_pair_pieces():
    """Material subsets' names (``Material.001``: often a DCC's defaults) shared by the two
    faces do not pair their pieces as prim names do: the eye still takes the eye by position,
    though its subset is named like the source tooth's; a subset holding ``lash`` still tells
    hair."""
    from facedt_usd.job import SubsetName

    src, ss = face((13,), 2, name="src")
    tgt, ts = face((13,), 1, name="tgt")
    offs = source_shapes(src, ss)
    s_lab = np.full(src.n_points, None, dtype=object)
    s_lab[ss[1]:ss[2]], s_lab[ss[2]:] = SubsetName("Material.001"), SubsetName("Material.002")
    t_lab = np.full(tgt.n_points, None, dtype=object)
    t_lab[ts[1]:ts[2]], t_lab[ts[2]:] = SubsetName("Material.002"), SubsetName("Material.001")
    sm, tm = markers(src, ss[1]), markers(tgt, ts[1])
    cfg = TransferConfig(sparse_tolerance=1e-7)
    out = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(), cfg,
                          source_labels=s_lab, target_labels=t_lab)
    eye = {q["piece"]: q for q in out.pieces}[f"component@{ts[1]}"]
    assert eye["matched_by"] == "position" and eye["source_piece"] == f"component@{ss[1]}"
    t_lab[ts[1]:ts[2]] = SubsetName("EyeLashes")
    out = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(), cfg,
                          source_labels=s_lab, target_labels=t_lab)
    assert {q["piece"]: q for q in out.pieces}[f"component@{ts[1]}"]["matched_by"] == "hair"


def test_an_eyes_second_layer_turns_with_the_eye():
    """The target's eye has two layers (an eyeball and a cornea round it: one centre, nearly
    one size), the source one: the one-to-one match gives the source eye to one layer, and
    the other layer takes the same match instead of following the lids."""
    src, ss = face((13,), 2, name="src")
    e, et = octa_sphere(1)
    g = grid(13)
    tgt, ts = assemble([g, (0.15 * e + EYE, et), (0.1 * e + TOOTH, et),
                        (0.16 * e + EYE, et)], "tgt")
    offs = source_shapes(src, ss)
    out = transfer_shapes(src, tgt, markers(src, ss[1]), markers(tgt, ts[1]), offs,
                          CorrespondenceConfig(), TransferConfig(sparse_tolerance=1e-7))
    rules = {q["piece"]: q for q in out.pieces}
    eye, cornea = rules[f"component@{ts[1]}"], rules[f"component@{ts[3]}"]
    assert eye["source_piece"] == cornea["source_piece"] == f"component@{ss[1]}"
    assert cornea["matched_by"] == "layer" and cornea["rule"] == "rigid"
    ids = np.arange(ts[3], tgt.n_points)
    r, t, res = kabsch(tgt.points[ids], tgt.points[ids] + out.target_offsets[0, ids])
    np.testing.assert_allclose(r, rot_y(20), atol=1e-9)  # the eye's turn, about its centre
    assert np.linalg.norm(t) < 1e-9 and res < 1e-9


def test_one_eyeball_for_the_sources_two_eye_layers_takes_the_outer_one():
    """The source's eye has two layers (an eyeball and an iris layer inside it that dilates:
    ICT's), the target one eyeball nearer the inner layer's size (MakeHuman's): it takes the
    outer layer, so it turns with the eye and does not take the dilation."""
    e, et = octa_sphere(2)
    g = grid(13)
    src, ss = assemble([g, (0.15 * e + EYE, et), (0.1 * e + TOOTH, et),
                        (0.13 * e + EYE, et)], "src")
    e1, et1 = octa_sphere(1)
    tgt, ts = assemble([grid(13), (0.13 * e1 + EYE, et1), (0.1 * e1 + TOOTH, et1)], "tgt")
    offs = source_shapes(src, ss)  # shape 0 turns the outer layer 20°
    inner = np.arange(ss[3], src.n_points)
    pi = src.points[inner]
    offs[0, inner] = (pi - EYE) @ rot_y(20) + EYE - pi  # the layers turn together
    dilate = np.zeros((1, src.n_points, 3))
    front = inner[(pi[:, 2] - EYE[2]) > 0.1]
    dilate[0, front, :2] = 0.3 * (src.points[front, :2] - EYE[:2])  # the pupil opens
    offs = np.concatenate([offs, dilate])
    out = transfer_shapes(src, tgt, markers(src, ss[1]), markers(tgt, ts[1]), offs,
                          CorrespondenceConfig(), TransferConfig(sparse_tolerance=1e-7))
    eye = {q["piece"]: q for q in out.pieces}[f"component@{ts[1]}"]
    assert eye["source_piece"] == f"component@{ss[1]}" and eye["rule"] == "rigid", eye
    ids = np.arange(ts[1], ts[2])
    r, t, res = kabsch(tgt.points[ids], tgt.points[ids] + out.target_offsets[0, ids])
    np.testing.assert_allclose(r, rot_y(20), atol=1e-9)
    assert np.abs(out.target_offsets[3, ids]).max() < 1e-12  # no dilation on the eyeball


def test_a_tiny_part_still_gets_a_rigid_fit():
    """A two-vertex target piece standing for part of a deforming source piece: its part is
    widened to enough source points for a fit, and it moves with them."""
    from facedt_usd.transfer.pieces import move_part

    rng = np.random.default_rng(3)
    piece = rng.uniform(-1, 1, size=(300, 3))
    offs = np.zeros((1, 300, 3))
    offs[0, piece[:, 1] < 0] = [0.0, -0.1, 0.0]  # the lower half drops, the upper stays
    target = np.array([[0.0, -0.6, 0.0], [0.05, -0.6, 0.0]])
    got = move_part(piece, offs, target, piece, lambda p: p)
    np.testing.assert_allclose(got[0], [[0.0, -0.1, 0.0]] * 2, atol=1e-9)


def test_a_groom_of_cards_follows_the_skin_card_by_card():
    """Facial hair exported as cards (``Beard``: hundreds of small quads rooted on the skin,
    each a piece of its own): every card vertex moves as its 4 nearest target skin vertices do
    (inverse-distance weights), whatever the number of cards (they are moved in one query,
    not one per card: a groom of 3,080 cards took 19.6 s piece by piece, 1.4 s together)."""
    from scipy.spatial import cKDTree

    from facedt_usd.transfer.pieces import follow_skin

    src, ss = face((13,), 2, name="src")
    g = grid(25)
    rng = np.random.default_rng(2)
    roots = g[0][rng.choice(len(g[0]), 300, replace=False)]
    card = np.array([[0.0, 0.0, 0.01], [0.02, 0.0, 0.01], [0.02, -0.01, 0.06],
                     [0.0, -0.01, 0.06]])
    quads = np.array([[0, 1, 2], [0, 2, 3]])
    tgt, ts = assemble([g] + [(r + card, quads) for r in roots], "tgt")
    labels = np.full(tgt.n_points, None, dtype=object)
    labels[ts[1]:] = "Beard"
    offs = source_shapes(src, ss)
    out = transfer_shapes(src, tgt, markers(src, ss[1]), markers(tgt, ts[1]), offs,
                          CorrespondenceConfig(), TransferConfig(sparse_tolerance=1e-7),
                          target_labels=labels)
    cards = [q for q in out.pieces if q["rule"] == "follow_skin"]
    assert len(cards) == 300 and all(q["matched_by"] == "hair" for q in cards)
    skin = np.arange(ts[1])
    skin_off = out.target_offsets[:, skin]
    assert np.abs(skin_off).max() > 1e-3  # the bump moves the skin under some cards
    d, i = cKDTree(tgt.points[skin]).query(tgt.points[ts[1]:], 4)
    w = 1.0 / np.maximum(d, 1e-12)
    w /= w.sum(1, keepdims=True)
    want = np.einsum("pk,spkj->spj", w, skin_off[:, i])
    np.testing.assert_allclose(out.target_offsets[:, ts[1]:], want, rtol=1e-12, atol=1e-15)
    for q in (0, 123, 299):  # one card alone, as the helper moves it
        ids = np.arange(ts[1] + 4 * q, ts[1] + 4 * q + 4)
        alone = follow_skin(tgt.points, tgt.points[skin], skin_off, ids)
        np.testing.assert_array_equal(out.target_offsets[:, ids], alone)
