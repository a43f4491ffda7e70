"""Lid contacts: margins found on the loops, rows that close a target eye of other proportions,
self-checks."""

import numpy as np
import pytest

from facedt_usd.config import TransferConfig
from facedt_usd.errors import UsageError
from facedt_usd.mesh import FaceMesh
from facedt_usd.transfer import TransferSolver, triangle_map
from facedt_usd.transfer.contacts import (
    closure_checks,
    contact_rows,
    face_window,
    find_margins,
    lid_path,
    region_closure,
    skin_visibility,
)
from facedt_usd.transfer.pieces import static_anchors


def eye_mesh(n, seed, half_height, name, opening=True):
    """A bumpy square facing +Z with an elliptic opening (semi-axes 0.7 × ``half_height``), its
    rim on the ellipse; different ``n``/``seed`` give another tessellation of the surface.
    Without the ``opening`` the square is whole (lids joined to the eye's surface, as on a
    raw scan) and the rim returned is empty."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    p = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    h = 2.0 / (n - 1)
    inner = (np.abs(p[:, 0]) < 1 - 1e-9) & (np.abs(p[:, 1]) < 1 - 1e-9)
    p[inner, :2] += rng.uniform(-0.2, 0.2, (inner.sum(), 2)) * h
    tris = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            tris += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    tris = np.array(tris)
    c = p[tris].mean(1)
    if not opening:
        p[:, 2] = 0.3 * np.cos(1.2 * p[:, 0]) * np.cos(1.2 * p[:, 1])
        return FaceMesh.from_triangles(p, tris, name=name), np.zeros(0, np.int64)
    tris = tris[(c[:, 0] / 0.7) ** 2 + (c[:, 1] / half_height) ** 2 >= 1]
    be = np.unique(FaceMesh.from_triangles(p.copy(), tris).boundary_edges)
    rim = be[(np.abs(p[be, 0]) < 0.95) & (np.abs(p[be, 1]) < 0.95)]
    p[rim, 1] = np.sign(p[rim, 1]) * half_height * np.sqrt(
        np.clip(1 - (p[rim, 0] / 0.7) ** 2, 0, None))
    p[:, 2] = 0.3 * np.cos(1.2 * p[:, 0]) * np.cos(1.2 * p[:, 1])
    return FaceMesh.from_triangles(p, tris, name=name), rim


def blink(mesh, half_height, fraction=1.0):
    """(n, 3) offsets closing ``fraction`` of the opening: the lids meet on y = 0."""
    p = mesh.points
    ye = half_height * np.sqrt(np.clip(1 - (p[:, 0] / 0.7) ** 2, 0, None))
    fall = np.clip(1 - (np.abs(p[:, 1]) - ye) / 0.5, 0, 1) ** 2
    off = np.zeros_like(p)
    off[:, 1] = -np.sign(p[:, 1]) * ye * fall * fraction
    z = 0.3 * np.cos(1.2 * p[:, 0]) * np.cos(1.2 * (p[:, 1] + off[:, 1]))
    off[:, 2] = np.where(fall > 0, z - p[:, 2], 0.0)
    return off


def eye_landmarks(mesh, rim):
    """(68,) ids with the right-eye points (36-41) on the rim, -1 elsewhere."""
    p = mesh.points
    ids = np.full(68, -1)
    ids[36], ids[39] = rim[np.argmin(p[rim, 0])], rim[np.argmax(p[rim, 0])]
    up, lo = rim[p[rim, 1] > 0], rim[p[rim, 1] < 0]
    for k, (arc, x) in enumerate(((up, -0.23), (up, 0.23), (lo, 0.23), (lo, -0.23))):
        ids[37 + k] = arc[np.argmin(np.abs(p[arc, 0] - x))]
    return ids


@pytest.fixture(scope="module")
def eyes():
    src, srim = eye_mesh(25, 1, 0.2, "src")
    tgt, trim = eye_mesh(18, 2, 0.4, "tgt")  # the target's eye opens twice as wide
    s_mg = find_margins(src, eye_landmarks(src, srim))
    t_mg = find_margins(tgt, eye_landmarks(tgt, trim))
    pairs = triangle_map(src.points, src.triangles, tgt.points, tgt.triangles, 0.02)
    return src, tgt, s_mg, t_mg, pairs


def test_margins_follow_the_eye_loop(eyes):
    src, tgt, s_mg, t_mg, _ = eyes
    assert set(s_mg) == {"eye_right"} and set(t_mg) == {"eye_right"}
    m = t_mg["eye_right"]
    np.testing.assert_allclose(m.height, [0, 1, 0], atol=0.05)
    # rest gap of the pairs = the ellipse's height at their width fraction
    mid = (m.tau > 0.2) & (m.tau < 0.8)  # the corners of a coarse loop sit off the ellipse
    x = -0.7 + m.tau[mid] * 1.4
    want = 2 * 0.4 * np.sqrt(1 - (x / 0.7) ** 2)
    assert np.abs(m.rest_gap[mid] - want).max() < 0.05
    assert m.band["upper"][0].size > 10 and m.band["lower"][0].size > 10


def _solve(eyes, offs, weight, band=1.0):
    src, tgt, s_mg, t_mg, pairs = eyes
    anchors = static_anchors(src, tgt, pairs, offs, 1e-6)
    rows = contact_rows(s_mg, t_mg, src.n_points, tgt.n_points, band_weight=band)
    ts = TransferSolver(src, tgt, pairs, anchors, contacts=rows, contact_weight=weight)
    return ts.solve_offsets(offs), ts


def test_a_source_blink_closes_a_target_eye_twice_as_open(eyes):
    src, tgt, s_mg, t_mg, _ = eyes
    offs = blink(src, 0.2)[None]
    s_close, _ = region_closure(s_mg["eye_right"], offs, 0.02)
    assert s_close[0] > 0.97  # the source's lids meet
    plain, _ = _solve(eyes, offs, 0.0)
    held, ts = _solve(eyes, offs, 10.0)
    assert ts.stats["contacts"] > len(t_mg["eye_right"].tau)
    c0, _ = region_closure(t_mg["eye_right"], plain, 0.02)
    c1, cross = region_closure(t_mg["eye_right"], held, 0.02)
    assert c0[0] < 0.7  # deformation gradients alone close the source's opening, not the target's
    assert c1[0] > 0.9, c1
    assert cross[0] < 0.01 * tgt.face_size  # and the lids do not cross
    # the whole lid travels, not just its rim: lid vertices 0.1 above the margin follow
    p = tgt.points
    ye = 0.4 * np.sqrt(np.clip(1 - (p[:, 0] / 0.7) ** 2, 0, None))
    lid = (np.abs(p[:, 0]) < 0.3) & (p[:, 1] > ye + 0.05) & (p[:, 1] < ye + 0.15)
    assert (-held[0, lid, 1]).mean() > 1.3 * (-plain[0, lid, 1]).mean()


def _ellipse_landmarks(mesh, half_height):
    """(68,) ids with the right-eye points (36-41) at the vertices nearest the ellipse's
    corners and its arcs at x = -/+0.23 (the lifted detection on a face with no opening)."""
    y = half_height * np.sqrt(1 - (0.23 / 0.7) ** 2)
    want = [(-0.7, 0.0), (-0.23, y), (0.23, y), (0.7, 0.0), (0.23, -y), (-0.23, -y)]
    ids = np.full(68, -1)
    for k, (x, yy) in enumerate(want):
        ids[36 + k] = int(np.argmin(np.linalg.norm(mesh.points[:, :2] - [x, yy], axis=1)))
    return ids


def test_lids_without_an_opening_close_along_the_path_through_their_landmarks(eyes):
    """A target whose eye has no hole (the lids joined to the eye's surface): no loop, so the
    margins are the skin's path through its six lid landmarks; the source's blink closes them
    as it closes the source's loop (it left them open without rows), and the switch turns the
    fallback off."""
    src, _, s_mg, _, _ = eyes
    tgt, _ = eye_mesh(18, 2, 0.4, "fused", opening=False)
    ids = _ellipse_landmarks(tgt, 0.4)
    assert find_margins(tgt, ids, lid_paths=False) == {}
    t_mg = find_margins(tgt, ids)
    m = t_mg["eye_right"]
    assert m.kind == "landmarks" and s_mg["eye_right"].kind == "loop"
    np.testing.assert_allclose(m.height, [0, 1, 0], atol=0.2)  # a path of grid edges
    mid = (m.tau > 0.2) & (m.tau < 0.8)
    x = -0.7 + m.tau[mid] * 1.4
    assert np.abs(m.rest_gap[mid] - 0.8 * np.sqrt(1 - (x / 0.7) ** 2)).max() < 0.15
    path = lid_path(tgt, ids[36:42])
    assert len(np.unique(path)) == len(path) and set(ids[36:42]) <= set(path.tolist())
    pairs = triangle_map(src.points, src.triangles, tgt.points, tgt.triangles, 0.02)
    offs = blink(src, 0.2)[None]
    closed = []
    for mg in ({}, t_mg):
        anchors = static_anchors(src, tgt, pairs, offs, 1e-6)
        rows = contact_rows(s_mg, mg, src.n_points, tgt.n_points, band_weight=1.0)
        out = TransferSolver(src, tgt, pairs, anchors, contacts=rows,
                             contact_weight=10.0).solve_offsets(offs)
        closed.append(region_closure(m, out, 0.02)[0][0])
    assert closed[0] < 0.7 and closed[1] > 0.9, closed


def test_a_lid_path_is_refused_where_the_mesh_has_an_opening(eyes):
    """Lids with a hole of their own take its loop: a path that touches a boundary, misses a
    landmark or repeats one is no margin."""
    _, tgt, _, t_mg, _ = eyes
    assert t_mg["eye_right"].kind == "loop"
    hole_ids = _ellipse_landmarks(tgt, 0.4)[36:42]
    assert lid_path(tgt, hole_ids) is None  # its landmarks sit on the opening's rim
    fused, _ = eye_mesh(18, 2, 0.4, "fused", opening=False)
    ids = _ellipse_landmarks(fused, 0.4)[36:42]
    assert lid_path(fused, np.r_[ids[:5], -1]) is None
    assert lid_path(fused, np.r_[ids[:5], ids[0]]) is None
    assert lid_path(fused, ids) is not None


def test_a_lid_path_follows_the_crease_between_its_landmarks():
    """Between its landmarks a lid path takes the skin's concave edges (the crease where a lid
    meets the eye's surface) over the shortest way: on a face with a groove along the eye's
    outline it keeps nearer the groove than the path by edge lengths, through the same six
    landmarks."""
    from facedt_usd.transfer.contacts import _crease_graph

    tgt, _ = eye_mesh(40, 3, 0.4, "grooved", opening=False)
    p = tgt.points.copy()
    r = np.sqrt((p[:, 0] / 0.7) ** 2 + (p[:, 1] / 0.4) ** 2)
    p[:, 2] -= 0.08 * np.exp(-((r - 1.0) / 0.06) ** 2)
    grooved = FaceMesh.from_triangles(p, tgt.triangles, name="grooved")
    ids = _ellipse_landmarks(grooved, 0.4)[36:42]
    plain = lid_path(grooved, ids)
    crease = lid_path(grooved, ids, _crease_graph(grooved, 16.0))
    assert set(ids) <= set(plain.tolist()) and set(ids) <= set(crease.tolist())
    off = lambda path: np.abs(r[path] - 1.0).mean()  # noqa: E731
    assert off(crease) < 0.7 * off(plain), (off(crease), off(plain))


def test_rows_hold_for_sums_of_shapes(eyes):
    """Two half blinks summed at run time close the target's eye as one full blink does (the
    rows are linear in the shape; the gradient part nearly so)."""
    src, _, _, t_mg, _ = eyes
    half = blink(src, 0.2, 0.5)
    both, _ = _solve(eyes, np.stack([half, 2 * half]), 10.0)
    c, cross = region_closure(t_mg["eye_right"], np.stack([2 * both[0], both[1]]), 0.02)
    assert c.min() > 0.9 and abs(c[0] - c[1]) < 0.03, c


def test_a_shape_that_opens_the_eye_opens_the_target_in_proportion(eyes):
    src, _, s_mg, t_mg, _ = eyes
    wide = -0.3 * blink(src, 0.2)[None]
    held, _ = _solve(eyes, wide, 10.0)
    cs, _ = region_closure(s_mg["eye_right"], wide, 0.02)
    ct, _ = region_closure(t_mg["eye_right"], held, 0.02)
    assert cs[0] < -0.2 and abs(ct[0] - cs[0]) < 0.1


def test_self_check_reports_closure_and_warns_on_a_slit(eyes):
    src, tgt, s_mg, t_mg, _ = eyes
    offs = blink(src, 0.2)[None]
    plain, _ = _solve(eyes, offs, 0.0)
    held, _ = _solve(eyes, offs, 10.0)
    bad = closure_checks(s_mg, t_mg, offs, plain, to_mm=10.0)[0]
    good = closure_checks(s_mg, t_mg, offs, held, to_mm=10.0)[0]
    assert set(good) == {"eye_left", "eye_right", "lips", "status", "warnings"}
    assert good["eye_left"] is None and good["lips"] is None
    assert set(good["eye_right"]) == {"closure", "source_closure", "crossing_mm"}
    assert good["status"] == "ok" and not good["warnings"]
    assert bad["status"] == "warning" and "eye_right" in bad["warnings"][0]
    assert bad["eye_right"]["closure"] < 0.7 < good["eye_right"]["closure"]


def test_contact_options_are_checked():
    with pytest.raises(UsageError):
        TransferConfig(contact_regions="eyes")
    with pytest.raises(UsageError):
        TransferConfig(contact_weight=-1)
    with pytest.raises(UsageError, match="contact_absolute_from"):
        TransferConfig(contact_absolute_from=2.5)
    with pytest.raises(UsageError, match="threads"):
        TransferConfig(threads=0)


def test_self_check_warns_on_a_crossing_the_source_does_not_make(eyes):
    src, tgt, s_mg, t_mg, _ = eyes
    offs = blink(src, 0.2)[None]
    held, _ = _solve(eyes, offs, 10.0)
    m = t_mg["eye_right"]
    push = np.zeros_like(held)
    push[0, np.unique(m.upper), 1] = -0.1  # the upper lid 0.1 further down: through the lower
    over = held + push
    got = closure_checks(s_mg, t_mg, offs, over, to_mm=10.0)[0]
    assert got["eye_right"]["crossing_mm"] > 0.3 and got["status"] == "warning"
    assert any("cross" in w for w in got["warnings"])
    # the same crossing where the source crosses as deeply is the source's design: no warning
    s_push = np.zeros_like(offs)
    s_push[0, np.unique(s_mg["eye_right"].upper), 1] = -0.1
    same = closure_checks(s_mg, t_mg, offs + s_push, over, to_mm=10.0)[0]
    assert not any("cross" in w for w in same["warnings"])
    # a target whose lid band is much denser than the source's hears of the work-around
    assert not any("contact_band_weight" in w for w in got["warnings"])
    dense = closure_checks(s_mg, t_mg, offs, over, to_mm=10.0, dense_band=0.0)[0]
    assert any("cross" in w and "contact_band_weight=0" in w for w in dense["warnings"])


def test_band_follows_the_source_lid_not_a_layer_in_front_of_it(eyes):
    """Lashes (tear shells) welded to the source's lid share the lid skin's width fraction and
    height beyond the margin but sit in front of it and sweep several times as far: a target
    lid vertex must follow the source's lid skin, not them (a decimated ICT lid followed
    ICT's lashes 10.8 mm off in eyeBlink)."""
    import dataclasses

    src, tgt, s_mg, t_mg, _ = eyes
    s = s_mg["eye_right"]
    ids, tau, eta, zeta = s.band["upper"]
    lash = src.n_points + np.arange(len(ids))  # a copy of the band 0.4 × width in front
    band = dict(s.band, upper=(np.r_[ids, lash], np.r_[tau, tau], np.r_[eta, eta],
                               np.r_[zeta, zeta + 0.4]))
    s2 = {"eye_right": dataclasses.replace(s, band=band)}
    ns = src.n_points + len(lash)
    rows = contact_rows(s2, t_mg, ns, tgt.n_points, band_weight=1.0)
    on_lash = np.abs(rows.source[:, src.n_points:]).sum()
    assert rows.source.shape == (len(rows), ns) and np.abs(rows.source).sum() > 0
    assert on_lash == 0.0, on_lash


def test_a_motion_both_lids_share_is_not_scaled_by_the_gap_ratio(eyes):
    """A look down moves both lids together: the band rows hold the lid relative to the facing
    margin, so the target's twice-as-open eye does not make its lids travel twice as far
    through them (the absolute margin rows, off here, scale it by design)."""
    src, tgt, _, t_mg, _ = eyes
    p = src.points
    fall = np.clip((1 - np.abs(p[:, :2]).max(1)) / 0.1, 0, 1)  # all but the border
    offs = np.zeros_like(p)
    offs[:, 1] = -0.1 * fall
    plain, _ = _solve(eyes, offs[None], 0.0)
    held, _ = _solve(eyes, offs[None], 10.0)
    band = np.r_[t_mg["eye_right"].band["upper"][0], t_mg["eye_right"].band["lower"][0]]
    ratio = (held[0, band, 1]).mean() / (plain[0, band, 1]).mean()
    assert 0.8 < ratio < 1.2, ratio


def test_the_target_band_takes_the_hidden_back_of_the_lid(eyes):
    """Front visibility leaves out the lid's back (behind the eyeball on a real face); with
    ``hidden`` the band takes the hidden skin near the margin along the surface (so it moves
    with the lid instead of dragging it: measured on MakeHuman, docs/transfer.md); hidden skin
    far from the margin stays out."""
    src, tgt, s_mg, _, _ = eyes
    p = tgt.points
    ye = 0.4 * np.sqrt(np.clip(1 - (p[:, 0] / 0.7) ** 2, 0, None))
    above = p[:, 1] - ye
    near = (np.abs(p[:, 0]) < 0.3) & (above > 0.01) & (above < 0.2)
    far = (np.abs(p[:, 0]) < 0.3) & (above > 0.5)
    visible = ~(near | far)  # pretend the skin just above the rim and far above is hidden
    _, rim = eye_mesh(18, 2, 0.4, "tgt")  # the fixture's target, its rim
    lm = eye_landmarks(tgt, rim)
    m0 = find_margins(tgt, lm, visible=visible)["eye_right"]
    m1 = find_margins(tgt, lm, visible=visible, hidden=0.2)["eye_right"]
    b0, b1 = set(m0.band["upper"][0].tolist()), set(m1.band["upper"][0].tolist())
    assert not b0 & set(np.flatnonzero(near | far).tolist())
    assert near.sum() >= 3 and set(np.flatnonzero(near).tolist()) <= b1
    assert not b1 & set(np.flatnonzero(far).tolist())
    # and the rows hold them (relative to the facing margin, as the visible band)
    rows = contact_rows(s_mg, {"eye_right": m1}, src.n_points, tgt.n_points, band_weight=1.0)
    held = np.flatnonzero(np.abs(rows.target).sum(0).A1 > 0)
    assert set(np.flatnonzero(near).tolist()) <= set(held.tolist())


def test_a_lid_overlap_in_proportion_to_the_source_s_is_not_a_crossing(eyes):
    """Real lids overlap when they close (ICT's blink by 4-51 % of the gap, MakeHuman's by up to
    69 %): the target's margins overlapping by the source's overlap times the gap ratio is
    what the rows ask, no warning; deeper than that warns even though the source overlaps."""
    src, tgt, s_mg, t_mg, _ = eyes
    offs = blink(src, 0.2)[None]
    held, _ = _solve(eyes, offs, 10.0)
    s_up, t_up = np.unique(s_mg["eye_right"].upper), np.unique(t_mg["eye_right"].upper)
    s_over = offs.copy()
    s_over[0, s_up, 1] -= 0.05  # the source's upper margin 0.05 past the lower one
    ratio = np.median(t_mg["eye_right"].rest_gap / s_mg["eye_right"].rest_gap)
    for extra, warns in ((0.0, False), (0.1, True)):
        t_over = held.copy()
        t_over[0, t_up, 1] -= 0.05 * ratio + extra
        got = closure_checks(s_mg, t_mg, s_over, t_over, to_mm=10.0)[0]
        assert got["eye_right"]["crossing_mm"] > 0.3
        assert any("cross" in w for w in got["warnings"]) == warns, got


def test_a_crossing_the_margins_have_at_rest_is_not_a_shape_s_crossing(eyes):
    """Lips that touch at rest may cross a little there already (a stylized head's lips did by
    0.35 mm): a shape that leaves the margins alone does not cross them, one that pushes them
    further counts from the rest's crossing."""
    import dataclasses
    _, tgt, _, t_mg, _ = eyes
    m = t_mg["eye_right"]
    g = m.rest_gap.copy()
    g[3] = -0.05  # this pair's upper point 0.05 below its lower one at rest
    touching = dataclasses.replace(m, rest_gap=g)
    still = np.zeros((1, tgt.n_points, 3))
    _, cross = region_closure(touching, still, 0.02)
    assert cross[0] == 0.0
    down = still.copy()
    down[0, np.unique(m.upper[3]), 1] -= 0.03  # that pair's upper point 0.03 further down
    _, cross = region_closure(touching, down, 0.02)
    assert cross[0] == pytest.approx(0.03, abs=0.01)


def test_a_closing_shape_warns_when_the_target_s_margins_were_not_found(eyes):
    """A source blink onto a target whose eye loop the landmarks did not find: no rows held the
    lids and no closure can be measured, so the shape warns instead of passing unchecked; a
    shape that does not close the eye does not."""
    src, tgt, s_mg, _, _ = eyes
    offs = np.stack([blink(src, 0.2), 0.0 * blink(src, 0.2)])
    got = closure_checks(s_mg, {}, offs, np.zeros((2, tgt.n_points, 3)), to_mm=10.0)
    assert got[0]["status"] == "warning" and got[0]["eye_right"] is None
    assert any("margins were not found" in w for w in got[0]["warnings"]), got[0]
    assert got[1]["status"] == "ok", got[1]


def test_lid_skin_on_the_opening_side_of_the_margin_joins_the_band(eyes):
    """Where no eyeball hides it, the lid's rim can hang in front of the loop the landmarks find
    (an anime head's lids, in front of its open eye-white shell): that skin lies on the opening's
    side of the margin, so the height rule leaves it out; near the margin along the skin it is
    the lid's, and with ``hidden`` it joins the band (left to the gradients it folded when the
    loop was pulled shut: 109 / 121 turned-over triangles on the anime head's blinks, 48 / 63
    with it, docs/transfer.md)."""
    _, tgt, _, _, _ = eyes
    p = tgt.points.copy()
    ye = 0.4 * np.sqrt(np.clip(1 - (p[:, 0] / 0.7) ** 2, 0, None))
    above = p[:, 1] - ye
    flap = (np.abs(p[:, 0]) < 0.3) & (above > 0.01) & (above < 0.2)
    p[flap, 1] -= above[flap] + 0.03  # below the rim's line, in front of it
    p[flap, 2] += 0.05
    hanging = FaceMesh.from_triangles(p, tgt.triangles, name="tgt")
    _, rim = eye_mesh(18, 2, 0.4, "tgt")
    lm = eye_landmarks(hanging, rim)
    visible = np.ones(len(p), dtype=bool)
    m0 = find_margins(hanging, lm, visible=visible)["eye_right"]
    m1 = find_margins(hanging, lm, visible=visible, hidden=0.2)["eye_right"]
    fl = set(np.flatnonzero(flap).tolist())
    assert len(fl) >= 3 and not fl & set(m0.band["upper"][0].tolist())
    assert fl <= set(m1.band["upper"][0].tolist())
    assert not fl & set(m1.band["lower"][0].tolist())


def test_an_eye_twice_as_open_splits_a_blink_between_its_lids_as_the_source_does(eyes):
    """The source's upper lid makes 90 % of its blink, the lower 10 %. With the pair rows alone
    the target (twice the opening) leaves the extra travel to the lids' stiffness; with its
    absolute rows (α = 2: full weight) each margin follows the source's in proportion."""
    src, tgt, s_mg, t_mg, pairs = eyes
    p = src.points
    offs = blink(src, 0.2)
    offs[p[:, 1] < 0] *= 0.2
    offs[p[:, 1] > 0] *= 1.8
    offs = offs[None]
    m = t_mg["eye_right"]
    shares = []
    for weight in (0.0, 1.0):
        anchors = static_anchors(src, tgt, pairs, offs, 1e-6)
        rows = contact_rows(s_mg, t_mg, src.n_points, tgt.n_points, band_weight=1.0,
                            absolute_weight=weight)
        assert len(rows) == len(contact_rows(s_mg, t_mg, src.n_points, tgt.n_points,
                                             band_weight=1.0)) + (2 * len(m.tau) if weight else 0)
        out = TransferSolver(src, tgt, pairs, anchors, contacts=rows,
                             contact_weight=10.0).solve_offsets(offs)[0]
        closed, _ = region_closure(m, out[None], 0.02)
        assert closed[0] > 0.95
        lower = ((out[m.lower] * m.lower_w[..., None]).sum(1) @ m.height).mean()
        shares.append(lower / m.rest_gap.mean())
    assert abs(shares[1] - 0.1) < 0.02 and abs(shares[1] - 0.1) < abs(shares[0] - 0.1) - 0.02, \
        shares


def test_absolute_rows_are_off_for_an_eye_of_the_source_s_proportions_or_smaller(eyes):
    src, tgt, s_mg, t_mg, _ = eyes
    own = contact_rows(s_mg, s_mg, src.n_points, src.n_points, absolute_weight=1.0)
    assert len(own) == len(contact_rows(s_mg, s_mg, src.n_points, src.n_points))
    # the other way round: the target's eye opens half as wide as the source's
    half = contact_rows(t_mg, s_mg, tgt.n_points, src.n_points, absolute_weight=1.0)
    assert len(half) == len(contact_rows(t_mg, s_mg, tgt.n_points, src.n_points))


def test_opening_side_band_skin_is_matched_by_its_fraction_of_the_gap(eyes):
    """Skin between the margins (a rim hanging in front of the loop) is placed by how far into
    the opening it reaches, as a fraction of the local gap, so half-way into a target opening
    twice as tall meets half-way into the source's; skin beyond the margin keeps its height
    over the width."""
    from facedt_usd.transfer.contacts import _into_opening

    _, _, s_mg, t_mg, _ = eyes
    s, t = s_mg["eye_right"], t_mg["eye_right"]
    tau = np.array([0.5, 0.5])
    for m in (s, t):
        gap = np.interp(0.5, m.tau, m.rest_gap)
        np.testing.assert_allclose(_into_opening(m, tau, np.array([-0.5 * gap / m.size, 0.2])),
                                   [-0.5, 0.2])


def test_a_gap_is_measured_across_the_width_in_the_image_plane():
    """A loop that leans into the depth (a jaw dropped at rest puts the lower lip's margin
    behind the upper one; a narrow eye's loop wraps round its eyeball) has a minor axis that
    leans with it. A margin's height is the image plane's direction across the width, so the
    rest gap is the gap a front view shows, whichever way the loop leans."""
    from facedt_usd.transfer.contacts import _margins

    t = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
    x = 0.5 * np.cos(t)
    up = np.sin(t) > 0
    for drop, back in ((-0.18, -0.14), (-0.03, 0.12)):  # a dropped jaw; a lid round a ball
        y = np.where(up, 0.02, drop) * np.abs(np.sin(t))
        z = np.where(up, 0.0, back) * np.abs(np.sin(t))
        pts = np.c_[x, y, z]
        m = _margins(pts, np.arange(len(pts)), 16, 0.1)
        np.testing.assert_allclose(m.height, [0.0, 1.0, 0.0], atol=1e-9)
        mid = np.abs(m.tau - 0.5) < 0.05
        np.testing.assert_allclose(m.rest_gap[mid], 0.02 - drop, atol=0.01)
        # the loop's own minor axis nearest the image plane, along which the lids' gap was
        # measured before, leans 20-36° into the depth
        vec = np.linalg.eigh(np.cov((pts - pts.mean(0)).T))[1]
        own = min((vec[:, 0], vec[:, 1]), key=lambda v: abs(v[2]))
        assert abs(own[2]) > 0.3, own


def _grid(x0, x1, y0, y1, z, n):
    """(n*n, 3) points and (2 (n-1)^2, 3) counter-clockwise (+Z facing) triangles of a plane."""
    xs, ys = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    pts = np.c_[xs.ravel(), ys.ravel(), np.full(n * n, z)]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    return pts, np.r_[np.c_[a, b, c], np.c_[a, c, d]]


def test_a_head_on_a_body_is_seen_at_a_head_s_scale():
    # a 100 mm face plate, skin 4 mm behind it (a lid's back behind the eyeball), and a body
    # 2 m across below: framed whole, a pixel is ~4 mm and the depth test's slack (3 px)
    # sees through the plate
    face, ft = _grid(-50, 50, -50, 50, 0.0, 11)
    back, bt = _grid(-20, 20, -20, 20, -4.0, 5)
    body, yt = _grid(-1000, 1000, -2000, -120, -60.0, 5)
    pts = np.r_[face, back, body]
    tris = np.r_[ft, bt + len(face), yt + len(face) + len(back)]
    mesh = FaceMesh(pts, np.full(len(tris), 3), tris.ravel())
    skin = np.arange(len(pts))
    draw = np.ones(len(tris), dtype=bool)
    marks = face[[0, 10, 110, 120]]
    hidden = np.arange(len(face), len(face) + len(back))
    assert skin_visibility(mesh, skin, draw)[hidden].all()  # the whole mesh: seen through
    seen = skin_visibility(mesh, skin, draw, marks, 2.5)
    assert not seen[hidden].any()
    assert seen[:len(face)].all()
    # a head that fills its view is framed as it always was
    assert face_window(np.r_[face, back], marks, 2.5) is None
    lo, hi = face_window(pts, marks, 2.5)
    assert np.allclose(lo, (-125, -125)) and np.allclose(hi, (125, 125))
