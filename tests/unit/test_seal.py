"""Lips that seal: seal pairs found from the source's lip motion, the closing shape re-solved so
that opening + closing holds the target's lips as at rest (closed, where they stand apart at
rest), the seal's self-check."""

import numpy as np
import pytest

from facedt_usd.config import TransferConfig
from facedt_usd.errors import JobError, UsageError
from facedt_usd.mesh import FaceMesh
from facedt_usd.transfer import TransferSolver, triangle_map
from facedt_usd.transfer.contacts import _margins, find_margins, region_closure, seen_open
from facedt_usd.transfer.pieces import static_anchors
from facedt_usd.transfer.seal import (
    apply_seals,
    contact_gap,
    find_seal_pairs,
    open_share,
    seal_checks,
)

from .test_contacts import eye_mesh


def mouth_landmarks(mesh, rim):
    """(68,) ids with the inner-lip points (60-67) on the rim, -1 elsewhere."""
    p = mesh.points
    ids = np.full(68, -1)
    ids[60], ids[64] = rim[np.argmin(p[rim, 0])], rim[np.argmax(p[rim, 0])]
    up, lo = rim[p[rim, 1] > 0], rim[p[rim, 1] < 0]
    for k, x in zip((61, 62, 63), (-0.23, 0.0, 0.23)):
        ids[k] = up[np.argmin(np.abs(p[up, 0] - x))]
    for k, x in zip((65, 66, 67), (0.23, 0.0, -0.23)):
        ids[k] = lo[np.argmin(np.abs(p[lo, 0] - x))]
    return ids


def _fall(p, half_height, side, reach):
    ye = half_height * np.sqrt(np.clip(1 - (p[:, 0] / 0.7) ** 2, 0, None))
    on = (p[:, 1] < 0) if side == "lower" else (p[:, 1] > 0)
    across = np.clip(1 - (np.abs(p[:, 0]) / 1.0) ** 2, 0, 1)
    return np.where(on, np.clip(1 - (np.abs(p[:, 1]) - ye) / reach, 0, 1) ** 2, 0.0) * across


def shapes(mesh, half_height):
    """(4, n, 3): open (the jaw drops the lower lip and the chin), close (lifts the lower lip
    back, not the chin, and presses the upper lip
    0.3 down past the lower one: the source's own 'sealed' state is not its rest), smile (a
    small pull of the corners), close at half weight (an inbetween)."""
    p = mesh.points
    opn = np.zeros_like(p)
    opn[:, 1] = -0.8 * _fall(p, half_height, "lower", 1.2)
    press = np.zeros_like(p)
    f = _fall(p, half_height, "upper", 0.5)
    press[:, 1], press[:, 2] = -0.3 * f, 0.05 * f
    smile = np.zeros_like(p)
    smile[:, 0] = 0.03 * np.sign(p[:, 0]) * np.clip(np.abs(p[:, 0]) - 0.3, 0, None)
    lift = np.zeros_like(p)  # the lower lip only: the chin stays down, as in ICT's mouthClose
    lift[:, 1] = 0.8 * _fall(p, half_height, "lower", 0.3)
    close = lift + press
    return np.stack([opn, close, smile, 0.5 * close])


NAMES = [("jawOpen", 1.0), ("mouthClose", 1.0), ("mouthSmile", 1.0), ("mouthClose", 0.5)]


@pytest.fixture(scope="module")
def lips():
    src, srim = eye_mesh(27, 3, 0.05, "src")
    tgt, trim = eye_mesh(20, 4, 0.05, "tgt")  # another tessellation
    s_mg = find_margins(src, mouth_landmarks(src, srim))
    t_mg = find_margins(tgt, mouth_landmarks(tgt, trim))
    pairs = triangle_map(src.points, src.triangles, tgt.points, tgt.triangles, 0.02)
    return src, tgt, s_mg, t_mg, pairs, shapes(src, 0.05)


def _plain(lips):
    src, tgt, _, _, pairs, offs = lips
    anchors = static_anchors(src, tgt, pairs, offs, 1e-6)
    return TransferSolver(src, tgt, pairs, anchors).solve_offsets(offs)


def _sealed(lips, **cfg):
    src, tgt, s_mg, t_mg, pairs, offs = lips
    out = _plain(lips)

    def make(rows, sub):
        anchors = static_anchors(src, tgt, pairs, sub, 1e-6)
        return TransferSolver(src, tgt, pairs, anchors, contacts=rows, contact_weight=10.0)

    found = apply_seals(s_mg, t_mg, offs, out, NAMES, TransferConfig(**cfg), make, "src")
    return out, found


def test_seal_pair_found_from_the_lip_motion(lips):
    _, _, s_mg, _, _, offs = lips
    assert set(s_mg) == {"lips"}
    names = [("A", 1.0), ("B", 1.0), ("C", 1.0), ("B", 0.5)]
    found = find_seal_pairs(s_mg["lips"], offs, names)
    assert [(p.opening_name, p.closing_name) for p in found] == [("A", "B")]
    assert found[0].residual < 0.5 and found[0].opening_width > 0.25
    # the order of the shapes and their names do not matter
    rev = find_seal_pairs(s_mg["lips"], offs[::-1], names[::-1])
    assert [(p.opening_name, p.closing_name) for p in rev] == [("A", "B")]
    assert find_seal_pairs(s_mg["lips"], offs, names, spec="") == []
    # nothing opens the lips far enough: no pair
    assert find_seal_pairs(s_mg["lips"], offs, names, opening=5.0) == []
    # a closing shape that does not cancel the opening well enough is refused
    assert find_seal_pairs(s_mg["lips"], offs, names, residual=0.05) == []


def test_explicit_seal_pairs_by_name(lips):
    _, _, s_mg, _, _, offs = lips
    got = find_seal_pairs(s_mg["lips"], offs, NAMES, spec="JAWOPEN+mouthclose")
    assert [(p.opening, p.closing) for p in got] == [(0, 1)]
    with pytest.raises(JobError, match="mouthShut"):
        find_seal_pairs(s_mg["lips"], offs, NAMES, spec="jawOpen+mouthShut")
    with pytest.raises(JobError, match="itself"):
        find_seal_pairs(s_mg["lips"], offs, NAMES, spec="jawOpen+jawOpen")


def test_opening_plus_closing_holds_the_target_lips_at_rest(lips):
    """``seal_mode = rest``: the sum holds the target's lips as at rest (the fixture's lips are
    an open slit on both faces; ``closed``, the default, is the test below)."""
    src, tgt, s_mg, t_mg, _, offs = lips
    m = t_mg["lips"]
    plain = _plain(lips)
    sealed, found = _sealed(lips, seal_mode="rest")
    assert [(p.opening_name, p.closing_name) for p in found] == [("jawOpen", "mouthClose")]
    # the source's sum presses the upper lip past the lower one; transferred as it is, the
    # target's lips cross
    _, xs = region_closure(s_mg["lips"], (offs[0] + offs[1])[None], 0.2)
    _, x0 = region_closure(m, (plain[0] + plain[1])[None], 0.2)
    assert xs[0] > 0.05 and x0[0] > 0.03, (xs, x0)
    rel = m.relative((sealed[0] + sealed[1])[None])[0]
    rel0 = m.relative((plain[0] + plain[1])[None])[0]
    _, x1 = region_closure(m, (sealed[0] + sealed[1])[None], 0.2)
    assert x1[0] < 0.002 and np.abs(rel).max() < 0.1 * np.abs(rel0).max(), (x1, rel, rel0)
    # the opening shape and the others keep their ordinary transfer
    np.testing.assert_array_equal(sealed[[0, 2]], plain[[0, 2]])
    # the inbetween at half weight holds half the opening
    half = m.relative((0.5 * sealed[0] + sealed[3])[None])[0]
    assert np.abs(half).max() < 0.1 * np.abs(rel0).max()
    # and the closing shape still closes what the opening opened, it is no rest pose
    assert (m.relative(sealed[1][None])[0] @ m.height).mean() < -0.2


def _parted(half_height):
    """The lips fixture with the target's lips ``half_height`` apart at rest (the source's:
    0.05)."""
    src, srim = eye_mesh(27, 3, 0.05, "src")
    tgt, trim = eye_mesh(20, 4, half_height, "tgt")
    s_mg = find_margins(src, mouth_landmarks(src, srim))
    t_mg = find_margins(tgt, mouth_landmarks(tgt, trim))
    pairs = triangle_map(src.points, src.triangles, tgt.points, tgt.triangles, 0.02)
    return src, tgt, s_mg, t_mg, pairs, shapes(src, 0.05)


def test_lips_apart_at_rest_close_to_the_source_closed_gap():
    """A neutral with the lips further apart than the source's (a relaxed jaw) seals in
    opening + closing (``closed``): its margins end the source's rest gap apart, scaled; held
    as at rest (``rest``) they stay open; the self-check tells which."""
    case = _parted(0.2)
    src, tgt, s_mg, t_mg, _, offs = case
    m = t_mg["lips"]
    closed = contact_gap(s_mg["lips"], m)
    assert open_share(s_mg["lips"], m) == 1.0  # open at rest well beyond the source's lips
    rest, _ = _sealed(case, seal_mode="rest")
    shut, found = _sealed(case)
    gap_rest = m.rest_gap + m.relative((rest[0] + rest[1])[None])[0] @ m.height
    gap_shut = m.rest_gap + m.relative((shut[0] + shut[1])[None])[0] @ m.height
    mid = (m.tau > 0.2) & (m.tau < 0.8)
    np.testing.assert_allclose(gap_rest[mid], m.rest_gap[mid], atol=0.1 * closed.mean())
    np.testing.assert_allclose(gap_shut[mid], closed[mid], atol=0.15 * closed.mean())
    _, x = region_closure(m, (shut[0] + shut[1])[None], 0.2)
    assert x[0] < 0.002, x
    # only the closing shape changed; the half-weight inbetween closes half of it
    np.testing.assert_array_equal(shut[[0, 2]], rest[[0, 2]])
    half = m.relative((0.5 * shut[0] + shut[3])[None])[0] @ m.height
    np.testing.assert_allclose(half[mid], 0.5 * (gap_shut - m.rest_gap)[mid],
                               atol=0.1 * closed.mean())
    ok = seal_checks(s_mg["lips"], m, found, offs, shut, 10.0)
    still = seal_checks(s_mg["lips"], m, found, offs, rest, 10.0, mode="rest")
    wrong = seal_checks(s_mg["lips"], m, found, offs, rest, 10.0)
    assert ok[0]["status"] == "ok", ok
    assert abs(ok[0]["gap_mm"] - ok[0]["closed_gap_mm"]) < 0.3
    assert still[0]["status"] == "ok" and still[0]["gap_mm"] > 2 * still[0]["closed_gap_mm"]
    assert wrong[0]["status"] == "warning" and "open" in wrong[0]["warnings"][0], wrong


def _lips_in_front(mesh, half_height, slit, depth=0.15):
    """``mesh`` with two lips in front of its opening: sheets (a piece of the same mesh)
    ``depth`` in front of the opening's surface, over its width, from ``slit`` / 2 above and
    below its middle to beyond its rim: lips that touch (``slit`` 0) in front of a mouth hole
    cut behind them, or stand ``slit`` apart there."""
    p = mesh.points
    n = 12
    x = np.linspace(-0.8, 0.8, 2 * n)
    z = 0.3 + depth  # the opening's surface peaks at 0.3 at its middle
    pts, tris = [], []
    for sign in (1.0, -1.0):
        y = sign * np.linspace(slit / 2, half_height + 0.1, n)
        gx, gy = np.meshgrid(x, y)
        base = len(p) + sum(len(q) for q in pts)
        pts.append(np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, z)])
        for i in range(n - 1):
            for j in range(2 * n - 1):
                a = base + i * 2 * n + j
                quad = [[a, a + 1, a + 2 * n + 1], [a, a + 2 * n + 1, a + 2 * n]]
                tris += quad if sign > 0 else [t[::-1] for t in quad]
    return FaceMesh.from_triangles(np.vstack([p] + pts), np.vstack([mesh.triangles, tris]),
                                   name=mesh.name)


def test_only_the_gap_the_camera_sees_open_counts():
    """``seen_open``: a loop whose gap lies bare keeps its rest gap; lips that touch in front
    of it hide all of it; lips standing a slit apart in front of it show that slit."""
    tgt, rim = eye_mesh(20, 4, 0.2, "tgt")
    bare = find_margins(tgt, mouth_landmarks(tgt, rim))["lips"]
    np.testing.assert_array_equal(bare.open_gap, bare.rest_gap)
    shut = _lips_in_front(tgt, 0.2, 0.0)
    m = find_margins(shut, mouth_landmarks(shut, rim))["lips"]
    np.testing.assert_array_equal(m.upper, bare.upper)  # the same loop, behind the lips
    assert np.all(m.open_gap == 0.0) and np.all(m.rest_gap > 0.1), m.open_gap
    slit = _lips_in_front(tgt, 0.2, 0.12)
    mid = (bare.tau > 0.3) & (bare.tau < 0.7)
    seen = seen_open(slit, m)[mid] / m.rest_gap[mid]
    np.testing.assert_allclose(seen, 0.12 / m.rest_gap[mid], atol=1.5 / 16)


def test_lips_that_touch_in_front_of_a_mouth_hole_behind_them_are_held_as_at_rest():
    """A mouth hole cut at the back of the lips (where a mouth bag begins) stands far apart,
    but the lips in front of it touch: ``closed`` holds them as at rest, to the bit, and the
    self-check reads the lips the camera sees (no gap left, none asked)."""
    src, srim = eye_mesh(27, 3, 0.05, "src")
    hole, trim = eye_mesh(20, 4, 0.2, "tgt")
    tgt = _lips_in_front(hole, 0.2, 0.0)
    s_mg = find_margins(src, mouth_landmarks(src, srim))
    t_mg = find_margins(tgt, mouth_landmarks(tgt, trim))
    pairs = triangle_map(src.points, src.triangles, tgt.points, tgt.triangles, 0.02)
    case = (src, tgt, s_mg, t_mg, pairs, shapes(src, 0.05))
    assert open_share(s_mg["lips"], t_mg["lips"]) == 0.0
    rest, _ = _sealed(case, seal_mode="rest")
    shut, found = _sealed(case)
    np.testing.assert_array_equal(shut, rest)
    check = seal_checks(s_mg["lips"], t_mg["lips"], found, case[5], shut, 10.0)[0]
    assert check["status"] == "ok" and abs(check["rest_gap_mm"]) < 1e-9, check
    assert abs(check["gap_mm"]) < 0.3, check


@pytest.mark.parametrize("half_height", [0.035, 0.07])
def test_lips_about_as_far_apart_as_the_source_are_held_as_at_rest(half_height):
    """Lips that stand at rest less than ``seal_open_from`` (2) × the source's closed gap apart
    (a closed slit sampled by another loop): ``closed`` is ``rest``, to the bit; further apart,
    the share closed ramps up to 1 at ``seal_open_full``."""
    case = _parted(half_height)
    src, tgt, s_mg, t_mg, _, offs = case
    assert open_share(s_mg["lips"], t_mg["lips"]) == 0.0
    rest, _ = _sealed(case, seal_mode="rest")
    shut, _ = _sealed(case)
    np.testing.assert_array_equal(shut, rest)
    wide = open_share(s_mg["lips"], t_mg["lips"], (1.0, 100.0))
    if half_height > 0.05:  # further apart than the source's: a share of a wide ramp
        assert 0.0 < wide < 0.1, wide
    else:
        assert wide == 0.0


def test_seal_mode_source_keeps_the_ordinary_transfer(lips):
    plain = _plain(lips)
    kept, found = _sealed(lips, seal_mode="source")
    assert [(p.opening_name, p.closing_name) for p in found] == [("jawOpen", "mouthClose")]
    np.testing.assert_array_equal(kept, plain)


def test_seal_off_changes_nothing(lips):
    plain = _plain(lips)
    off, found = _sealed(lips, seal_pairs="")
    assert found == []
    np.testing.assert_array_equal(off, plain)


def test_seal_check_reports_and_warns(lips):
    _, _, s_mg, t_mg, _, offs = lips
    plain = _plain(lips)
    sealed, found = _sealed(lips)
    ok = seal_checks(s_mg["lips"], t_mg["lips"], found, offs, sealed, 10.0)
    bad = seal_checks(s_mg["lips"], t_mg["lips"], found, offs, plain, 10.0)
    kept = seal_checks(s_mg["lips"], t_mg["lips"], found, offs, plain, 10.0,
                       mode="source")
    assert ok[0]["opening"] == "jawOpen" and ok[0]["closing"] == "mouthClose"
    assert ok[0]["status"] == "ok" and ok[0]["crossing_mm"] < 0.3
    assert bad[0]["status"] == "warning" and bad[0]["crossing_mm"] > 0.3
    assert any("cross" in w for w in bad[0]["warnings"])
    assert ok[0]["source_crossing_mm"] > 0.3  # the source itself presses past
    # keeping the source's sealed state, a crossing within the source's own is no warning
    assert kept[0]["mode"] == "source" and kept[0]["status"] == "ok", kept


def test_seal_options_are_checked():
    with pytest.raises(UsageError, match="seal_pairs"):
        TransferConfig(seal_pairs="jawOpen")
    with pytest.raises(UsageError, match="seal_mode"):
        TransferConfig(seal_mode="auto")
    with pytest.raises(UsageError, match="seal_band"):
        TransferConfig(seal_band=-1.0)
    assert TransferConfig(seal_pairs="jawOpen+mouthClose, a+b").seal_pairs
    assert TransferConfig(seal_pairs="").seal_pairs == ""


def test_upper_lip_is_the_one_above_even_when_the_margins_cross_at_rest():
    """Lips that touch at rest can have their margins cross (the upper one dipping below the
    lower one): the upper margin is the one whose skin beyond the loop lies above."""
    mesh, rim = eye_mesh(41, 3, 0.1, "touching")
    p = mesh.points.copy()
    up = rim[p[rim, 1] > 0]
    lo = rim[p[rim, 1] < 0]
    inner = np.abs(p[rim, 0]) < 0.6
    p[rim[inner & (p[rim, 1] > 0)], 1] -= 0.25  # the upper margin now below the lower one
    p[rim[inner & (p[rim, 1] < 0)], 1] += 0.25
    loop = find_margins(mesh, mouth_landmarks(mesh, rim))["lips"].loop
    m = _margins(p, loop, 16, 0.1, mesh.adjacency)
    # the arcs' own heights mislead: most of the 'upper' arc is the lower lip's
    assert np.isin(_margins(p, loop, 16, 0.1).upper_arc, lo).mean() > 0.5
    assert np.isin(m.upper_arc, up).mean() > 0.9 and np.isin(m.lower_arc, lo).mean() > 0.9
    assert np.median(m.rest_gap) < 0  # crossed at rest, and read so


def test_the_pipeline_names_every_row_for_the_seal():
    from types import SimpleNamespace as NS

    from facedt_usd.pipeline import _report_seals, _row_names
    from facedt_usd.report import Report

    layout = [{"shape": NS(name="jawOpen"), "row": 0, "inbetweens": []},
              {"shape": NS(name="mouthClose"), "row": 1,
               "inbetweens": [(NS(weight=0.5), 2)]}]
    assert _row_names(layout, 4) == [("jawOpen", 1.0), ("mouthClose", 1.0),
                                     ("mouthClose", 0.5), (None, 0.0)]  # row 3: a frame
    report = Report()
    report.targets["/T"] = {}
    seal = {"opening": "jawOpen", "closing": "mouthClose", "warnings": ["lips: open"]}
    _report_seals(report, "/T", [seal])
    assert report.targets["/T"]["seals"] == [seal]
    assert any("jawOpen + mouthClose" in f["message"] for f in report.to_dict()["findings"])


def test_a_vertex_a_lip_row_holds_is_never_a_static_anchor(lips):
    """An anime mouth narrower than the source's lies partly under source skin the closing shape
    does not move: held at rest as static, those lip vertices left the seal unmet (4.9 mm
    open); the driver frees every vertex a row holds."""
    from facedt_usd.transfer.contacts import contact_rows
    from facedt_usd.transfer.correspondence import Correspondence
    from facedt_usd.transfer.driver import _skin_solver
    from facedt_usd.transfer.pieces import split_pieces

    src, tgt, s_mg, t_mg, pairs, offs = lips
    close = offs[1:2].copy()
    close[0, src.points[:, 0] > 0.2] = 0.0  # the closing shape leaves one side still
    sp_, tp_ = split_pieces(src, np.array([0])), split_pieces(tgt, np.array([0]))
    corr = Correspondence(src.points.copy(), pairs, np.zeros(tgt.n_points, np.int64),
                          np.zeros(tgt.n_points))
    rows = contact_rows(s_mg, t_mg, src.n_points, tgt.n_points, band_weight=1.0)
    held = np.unique(rows.target.indices)
    tcfg = TransferConfig(sparse_tolerance=1e-6)
    plain = static_anchors(src, tgt, pairs, close, 1e-6 * src.face_size)
    assert np.isin(held, plain).any()  # without the rule some would be anchored
    _, anchors, _, _ = _skin_solver(src, sp_, tp_, corr, close, tcfg, rows)
    assert len(anchors) and not np.isin(held, anchors).any()
    _, without, _, _ = _skin_solver(src, sp_, tp_, corr, close, tcfg, None)
    assert np.isin(held, without).any()


def test_a_target_whose_lips_are_not_found_says_the_source_s_seal_is_not_applied():
    """The source seals its lips in jawOpen + mouthClose, but the target's lip margins are not
    found (its mouth landmarks missing or refused, as behind a scan's floaters): the pair is
    transferred without its seal, and the output says so rather than leave the lips open in
    silence (``TransferOutput.unsealed``; a warning in the report)."""
    from facedt_usd.config import CorrespondenceConfig
    from facedt_usd.pipeline import _report_contacts
    from facedt_usd.report import Report
    from facedt_usd.transfer import transfer_shapes

    src, srim = eye_mesh(27, 3, 0.05, "src")
    tgt, trim = eye_mesh(20, 4, 0.05, "tgt")
    offs = shapes(src, 0.05)
    s_lm = mouth_landmarks(src, srim)
    probes = np.array([[-0.9, -0.9], [0.9, -0.9], [-0.9, 0.9], [0.9, 0.9], [0.0, 0.6],
                       [0.0, -0.6], [0.8, 0.0], [-0.8, 0.0]])

    def markers(mesh):
        return np.array([int(np.argmin(np.linalg.norm(mesh.points[:, :2] - q, axis=1)))
                         for q in probes])

    cfg = TransferConfig(sparse_tolerance=1e-7)
    for t_lm, want in ((mouth_landmarks(tgt, trim), ()),
                       (np.full(68, -1), (("jawOpen", "mouthClose"),))):
        out = transfer_shapes(src, tgt, markers(src), markers(tgt), offs[:2],
                              CorrespondenceConfig(), cfg, landmarks=(s_lm, t_lm),
                              shapes=NAMES[:2])
        assert out.unsealed == want
        assert bool(out.seals) == (not want)
        report = Report()
        report.targets["/T"] = {}
        _report_contacts(report, "/T", out, [])
        said = [f["message"] for f in report.to_dict()["findings"]
                if "lip margins were not found" in f["message"]]
        assert len(said) == len(want)
