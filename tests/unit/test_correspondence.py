"""Correspondence phase: similarity alignment, fit, triangle map, closest points, bad markers."""

from dataclasses import replace

import numpy as np
import pytest

from facedt_usd.config import CorrespondenceConfig
from facedt_usd.errors import CorrespondenceError
from facedt_usd.geometry import closest_on_triangles, closest_points_on_mesh, triangle_normals
from facedt_usd.mesh import FaceMesh
from facedt_usd.transfer import align_similarity, build_correspondence
from tests.conftest import grid_triangles, subdivided_sphere


def height_grid(n, m=None, name="grid", scale=(1.0, 1.0, 1.0)):
    """Bumpy open surface over [-1, 1]², optionally scaled per axis."""
    m = m or n
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, m))
    x, y = x.ravel(), y.ravel()
    p = np.c_[x, y, 0.25 * np.exp(-2 * (x ** 2 + y ** 2)) + 0.05 * x * y] * scale
    return FaceMesh.from_triangles(p, grid_triangles(n, m), name=name)


def icosphere(level, name="sphere"):
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
                 dtype=float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    v, f = subdivided_sphere(v, f, level)
    return FaceMesh.from_triangles(v, f, name=name)


def uv_sphere(n_lat, n_lon, name="uvsphere"):
    pts = [[0, 0, 1.0]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * (j + 0.5 * (i % 2)) / n_lon
            pts.append([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    pts.append([0, 0, -1.0])
    pts = np.array(pts)
    tris = []
    ring = lambda i, j: 1 + (i - 1) * n_lon + (j % n_lon)  # noqa: E731
    for j in range(n_lon):
        tris.append([0, ring(1, j), ring(1, j + 1)])
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b = ring(i, j), ring(i, j + 1)
            c, d = ring(i + 1, j), ring(i + 1, j + 1)
            tris += [[a, c, d], [a, d, b]] if i % 2 == 0 else [[a, c, b], [b, c, d]]
    last = len(pts) - 1
    for j in range(n_lon):
        tris.append([last, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)])
    m = FaceMesh.from_triangles(pts, np.array(tris), name=name)
    # orient outwards
    n = triangle_normals(m.points, m.triangles)
    c = m.points[m.triangles].mean(1)
    tri = np.where(((n * c).sum(1) < 0)[:, None], m.triangles[:, ::-1], m.triangles)
    return FaceMesh.from_triangles(pts, tri, name=name)


def test_align_similarity_recovers_transform():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    dst = 2.5 * src @ q + [1.0, -2.0, 0.5]
    m = align_similarity(src, dst)
    np.testing.assert_allclose(src @ m[:3, :3] + m[3, :3], dst, atol=1e-10)
    np.testing.assert_allclose(m[:, 3], [0, 0, 0, 1])
    with pytest.raises(CorrespondenceError):
        align_similarity(src[:2], dst[:2])


def test_closest_point_on_triangles_matches_brute_force():
    rng = np.random.default_rng(2)
    a, b, c = (rng.normal(size=(200, 3)) for _ in range(3))
    p = 2 * rng.normal(size=(200, 3))
    got = closest_on_triangles(p, a, b, c)
    u, v = np.meshgrid(np.linspace(0, 1, 301), np.linspace(0, 1, 301))
    keep = (u + v) <= 1
    u, v = u[keep], v[keep]
    for i in range(0, 200, 10):
        samples = a[i] + u[:, None] * (b[i] - a[i]) + v[:, None] * (c[i] - a[i])
        best = np.linalg.norm(samples - p[i], axis=1).min()
        assert np.linalg.norm(got[i] - p[i]) <= best + 1e-9
        assert np.linalg.norm(got[i] - p[i]) >= best - 0.02


def test_closest_points_respect_normals_and_distance():
    m = height_grid(10)
    n = triangle_normals(m.points, m.triangles)
    q = m.points + [0, 0, 0.01]
    up = np.tile([0, 0, 1.0], (len(q), 1))
    cp, tri, d = closest_points_on_mesh(q, up, m.points, m.triangles, n, 0.1)
    assert (tri >= 0).all() and np.abs(d - 0.01).max() < 0.01
    _, tri2, d2 = closest_points_on_mesh(q, -up, m.points, m.triangles, n, 0.1)
    assert (tri2 == -1).all() and np.isinf(d2).all()
    _, tri3, _ = closest_points_on_mesh(q + [0, 0, 1], up, m.points, m.triangles, n, 0.1)
    assert (tri3 == -1).all()


def test_mesh_onto_itself_is_identity():
    m = height_grid(12)
    markers = np.array([0, 11, 132, 143, 66, 30])
    c = build_correspondence(m, m, markers, markers, CorrespondenceConfig())
    assert np.abs(c.deformed_source - m.points).max() < 1e-6
    ident = set(map(tuple, np.c_[np.arange(len(m.triangles)), np.arange(len(m.triangles))]))
    assert ident <= set(map(tuple, c.triangle_pairs.tolist()))
    np.testing.assert_array_equal(c.closest_source_vertex, np.arange(m.n_points))
    assert c.triangle_pairs.dtype == np.int64 and c.stats["marker_residual"] < 1e-9


def _marker_pairs(src_pts, tgt_pts, dirs_src, dirs_tgt):
    s = [int(np.argmin(np.linalg.norm(src_pts - d, axis=1))) for d in dirs_src]
    t = [int(np.argmin(np.linalg.norm(tgt_pts - d, axis=1))) for d in dirs_tgt]
    return np.array(s), np.array(t)


def test_grid_onto_scaled_remeshed_grid():
    scale = np.array([1.4, 0.8, 1.2])
    src = height_grid(15, name="src")
    tgt = height_grid(23, 19, name="tgt", scale=scale)
    corners = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [0, 0], [0, 1], [1, 0], [-1, 0]])
    sm, tm = _marker_pairs(src.points[:, :2], tgt.points[:, :2], corners, corners * scale[:2])
    c = build_correspondence(src, tgt, sm, tm, CorrespondenceConfig())
    # the fitted source lies on the target surface and where the scaling puts it
    expected = src.points * scale
    assert np.abs(c.deformed_source - expected)[:, :2].max() < 0.1
    ct = tgt.points[tgt.triangles].mean(1)
    cmapped = expected[src.triangles].mean(1)
    gap = np.linalg.norm(ct[c.triangle_pairs[:, 1]] - cmapped[c.triangle_pairs[:, 0]], axis=1)
    edge = np.linalg.norm(tgt.points[1] - tgt.points[0]) * 3
    assert np.percentile(gap, 95) < edge
    assert c.stats["target_triangles_covered"] == 1.0
    assert set(c.triangle_pairs[:, 0]) == set(range(len(src.triangles)))


def test_sphere_onto_ellipsoid_of_other_topology():
    src = icosphere(3, name="ico")
    scale = np.array([1.3, 1.0, 0.85])
    tgt0 = uv_sphere(20, 36)
    tgt = FaceMesh.from_triangles(tgt0.points * scale, tgt0.triangles, name="ellipsoid")
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                     [1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]], dtype=float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    sm, tm = _marker_pairs(src.points, tgt0.points, dirs, dirs)
    c = build_correspondence(src, tgt, sm, tm, CorrespondenceConfig(max_distance=0.3))
    # every fitted vertex lies on the ellipsoid
    r = np.linalg.norm(c.deformed_source / scale, axis=1)
    assert np.abs(r - 1).max() < 0.03
    # and near its own direction (no sliding): angle between the direction before and after
    back = c.deformed_source / scale
    cosang = (back / np.linalg.norm(back, axis=1, keepdims=True) * src.points).sum(1)
    ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    assert np.median(ang) < 5.0 and ang.max() < 12.0  # markers 60-90° apart hold the fit
    # mapped triangles face the same way on the ellipsoid as their sources on the sphere
    ns = src.points[src.triangles].mean(1)
    nt = tgt0.points[tgt0.triangles].mean(1)
    cos_pairs = (ns[c.triangle_pairs[:, 0]] * nt[c.triangle_pairs[:, 1]]).sum(1)
    assert np.degrees(np.arccos(np.clip(cos_pairs / 0.99, -1, 1))).max() < 20.0
    assert c.stats["target_triangles_covered"] == 1.0


def test_bad_markers_raise():
    m = height_grid(6, name="/World/Face")
    cfg = CorrespondenceConfig()
    good = np.array([0, 5, 30, 35, 14])
    with pytest.raises(CorrespondenceError, match="/World/Face"):
        build_correspondence(m, m, good[:3], good[:3], cfg)
    with pytest.raises(CorrespondenceError, match="out of range"):
        build_correspondence(m, m, good, np.r_[good[:4], 99], cfg)
    with pytest.raises(CorrespondenceError, match="duplicate"):
        build_correspondence(m, m, np.r_[good, 0], np.r_[good, 1], cfg)
    with pytest.raises(CorrespondenceError):
        build_correspondence(m, m, good, good[:4], cfg)
    # -1 entries are unused landmarks: four usable pairs remain and the fit runs
    c = build_correspondence(m, m, np.r_[good, -1], np.r_[good[:4], -1, 7], cfg)
    assert c.stats["markers"] == 4


def test_factor_reuse_matches_refactoring_every_step():
    src = icosphere(2, name="ico")
    tgt0 = uv_sphere(12, 20)
    tgt = FaceMesh.from_triangles(tgt0.points * [1.2, 1.0, 0.9], tgt0.triangles, name="ell")
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    sm, tm = _marker_pairs(src.points, tgt0.points, dirs, dirs)
    # the paper's unknowns in every step: the w_C = 1 step reuses the w_C = 0 factor
    cfg = CorrespondenceConfig(max_distance=0.3, fourth_vertex_steps=5,
                               fourth_vertex_first=False)
    reused = build_correspondence(src, tgt, sm, tm, cfg)
    assert any(s["solve"].startswith("pcg") for s in reused.stats["steps"])
    fresh = build_correspondence(src, tgt, sm, tm, replace(cfg, factor_reuse_ratio=0.0))
    assert all(s["solve"] == "factor" for s in fresh.stats["steps"])
    # both paths solve every step to round-off ...
    for st in reused.stats["steps"] + fresh.stats["steps"]:
        assert st["residual"] < 1e-10
    # ... and give the same fit up to a weakly determined local mode (0.3 % of the size here;
    # identical skin errors to 1e-8 mm on the ICT benchmark)
    assert np.abs(reused.deformed_source - fresh.deformed_source).max() < 0.01
    a = set(map(tuple, reused.triangle_pairs.tolist()))
    b = set(map(tuple, fresh.triangle_pairs.tolist()))
    assert len(a & b) >= 0.98 * max(len(a), len(b))


def test_soft_markers_resist_one_edge_of_marker_noise():
    """Markers moved one edge on a re-tessellated copy: the soft-marker fit stays closer to the
    unperturbed correspondence than the paper's hard markers do."""
    src = height_grid(17, name="src")
    tgt = height_grid(25, 21, name="tgt")  # the same surface, another tessellation
    g = np.array([-0.75, -0.25, 0.25, 0.75])
    grid = np.array([[a, b] for a in g for b in g])
    sm, tm = _marker_pairs(src.points[:, :2], tgt.points[:, :2], grid, grid)
    rng = np.random.default_rng(3)
    adj = tgt.adjacency
    noisy = np.array([rng.choice(adj[t].indices) for t in tm])  # one edge off, seeded
    cfg = CorrespondenceConfig()
    clean = build_correspondence(src, tgt, sm, tm, cfg).deformed_source
    soft = build_correspondence(src, tgt, sm, noisy, cfg)
    hard = build_correspondence(src, tgt, sm, noisy, replace(cfg, marker_softness=0.0))
    assert hard.stats["marker_residual"] == 0 and hard.stats["marker_moved_max"] == 0
    assert soft.stats["marker_moved_max"] > 0
    e_soft = np.linalg.norm(soft.deformed_source - clean, axis=1)
    e_hard = np.linalg.norm(hard.deformed_source - clean, axis=1)
    assert e_soft.mean() < 0.8 * e_hard.mean(), (e_soft.mean(), e_hard.mean())
    # and the correspondence itself (the same surface: the identity) is closer too
    assert np.linalg.norm(soft.deformed_source - src.points, axis=1).mean() < np.linalg.norm(
        hard.deformed_source - src.points, axis=1).mean()


def test_symmetric_closest_points_cover_a_narrow_target_ridge():
    """A narrow ridge on the target that no source vertex projects onto (a coarse source on a
    fine target): source -> target closest points leave the fitted surface below the ridge;
    the target -> source rows pull the source surface up onto it."""
    src = height_grid(11, name="src")
    tgt = height_grid(41, name="tgt")
    tp = tgt.points.copy()
    ridge = 0.12 * np.exp(-((tp[:, 0] - 0.1) / 0.06) ** 2)
    tp[:, 2] += ridge
    tgt = FaceMesh.from_triangles(tp, tgt.triangles, name="tgt")
    corners = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [0, -1], [0, 1]])
    sm, tm = _marker_pairs(src.points[:, :2], tgt.points[:, :2], corners, corners)
    cfg = CorrespondenceConfig()

    def gap_to_fit(c):
        fit = c.deformed_source
        n = triangle_normals(fit, src.triangles)
        on_ridge = (np.abs(tp[:, :2]) < 0.8).all(1) & (ridge > 0.06)
        _, _, d = closest_points_on_mesh(tp[on_ridge], None, fit, src.triangles, n, np.inf)
        return d

    sym = build_correspondence(src, tgt, sm, tm, cfg)
    assert all(s["reverse_matched"] > 0 for s in sym.stats["steps"] if s["w_c"] >= 500)
    one = build_correspondence(src, tgt, sm, tm, replace(cfg, symmetric_weight=0.0))
    assert all(s["reverse_matched"] == 0 for s in one.stats["steps"])
    d_sym, d_one = gap_to_fit(sym), gap_to_fit(one)
    # (0.079 vs 0.121 max, 0.076 vs 0.114 mean: the 11×11 source cannot follow it fully)
    assert d_sym.max() < 0.75 * d_one.max(), (d_sym.max(), d_one.max())
    assert d_sym.mean() < 0.75 * d_one.mean(), (d_sym.mean(), d_one.mean())


def test_released_markers_give_way_to_the_surface():
    """Markers two edges off on a re-tessellated copy: released after the first fit, the fitted
    source ends nearer the true correspondence (the identity) than with every marker held, and
    a face onto itself is still exact with released markers."""
    src = height_grid(17, name="src")
    tgt = height_grid(25, 21, name="tgt")
    g = np.array([-0.75, -0.25, 0.25, 0.75])
    grid = np.array([[a, b] for a in g for b in g])
    sm, tm = _marker_pairs(src.points[:, :2], tgt.points[:, :2], grid, grid)
    rng = np.random.default_rng(5)
    adj = tgt.adjacency
    noisy = tm.copy()
    for _ in range(2):
        noisy = np.array([rng.choice(adj[t].indices) for t in noisy])
    cfg = CorrespondenceConfig()
    held = build_correspondence(src, tgt, sm, noisy, cfg)
    free = build_correspondence(src, tgt, sm, noisy, cfg, hold=np.zeros(len(sm), bool))
    assert held.stats["markers_released"] == 0 and free.stats["markers_released"] == len(sm)
    e_held = np.linalg.norm(held.deformed_source - src.points, axis=1)
    e_free = np.linalg.norm(free.deformed_source - src.points, axis=1)
    assert e_free.mean() < 0.95 * e_held.mean(), (e_free.mean(), e_held.mean())
    assert e_free[sm].mean() < 0.95 * e_held[sm].mean(), (e_free[sm].mean(), e_held[sm].mean())
    same = build_correspondence(src, src, sm, sm, cfg, hold=np.zeros(len(sm), bool))
    assert np.abs(same.deformed_source - src.points).max() < 1e-6
    with pytest.raises(CorrespondenceError):
        build_correspondence(src, tgt, sm, noisy, cfg, hold=np.zeros(3, bool))


def test_surface_gradient_operator_gives_in_plane_maps():
    from facedt_usd.transfer.sparse import surface_gradient_operator

    m = height_grid(6)
    rng = np.random.default_rng(3)
    lin = rng.normal(size=(3, 3))
    moved = m.points @ lin.T + [0.3, -0.2, 0.1]
    a, valid = surface_gradient_operator(m.points, m.triangles)
    assert a.shape == (3 * len(m.triangles), m.n_points) and valid.all()
    t = np.stack([a @ moved[:, d] for d in range(3)])  # (3 d, 3 t)
    t = t.reshape(3, -1, 3).transpose(1, 0, 2)  # (t, 3, 3): T_j[d, k]
    p = m.points[m.triangles]
    edges = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)  # (t, 3, 2)
    # the in-plane edges map as the linear map does; the normal maps to zero
    np.testing.assert_allclose(t @ edges, lin @ edges, atol=1e-9)
    n = triangle_normals(m.points, m.triangles)
    np.testing.assert_allclose(np.einsum("tdk,tk->td", t, n), 0.0, atol=1e-9)


def test_vertex_only_and_fourth_vertex_fits_agree():
    """The vertex-only fit, the paper's fourth-vertex fit and the default (the paper's unknowns
    in the soft-marker step only) land on the same surface at nearly the same places (sphere
    onto an ellipsoid of another topology)."""
    src = icosphere(3, name="ico")
    scale = np.array([1.3, 1.0, 0.85])
    tgt0 = uv_sphere(20, 36)
    tgt = FaceMesh.from_triangles(tgt0.points * scale, tgt0.triangles, name="ellipsoid")
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                     [1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]], dtype=float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    sm, tm = _marker_pairs(src.points, tgt0.points, dirs, dirs)
    default = CorrespondenceConfig(max_distance=0.3)
    cfg = replace(default, fourth_vertex_first=False)
    fast = build_correspondence(src, tgt, sm, tm, replace(cfg, fourth_vertex_steps=0))
    paper = build_correspondence(src, tgt, sm, tm, replace(cfg, fourth_vertex_steps=5))
    mixed = build_correspondence(src, tgt, sm, tm, replace(cfg, fourth_vertex_steps=1))
    first = build_correspondence(src, tgt, sm, tm, default)
    assert fast.stats["unknowns"] == src.n_points - len(sm)
    assert paper.stats["unknowns"] == src.n_points + len(src.triangles) - len(sm)
    # the default's last steps are vertex-only; its first is the paper's (a factor either way)
    assert first.stats["unknowns"] == fast.stats["unknowns"]
    assert not np.array_equal(first.deformed_source, fast.deformed_source)
    for c in (fast, paper, mixed, first):
        r = np.linalg.norm(c.deformed_source / scale, axis=1)
        assert np.abs(r - 1).max() < 0.03
    # the same placement within a fifth of an edge (median; 0.14 here) and half an edge (worst)
    edge = float(np.median(np.linalg.norm(src.points[src.triangles[:, 0]]
                                          - src.points[src.triangles[:, 1]], axis=1)))
    diff = np.linalg.norm(fast.deformed_source - paper.deformed_source, axis=1)
    assert np.median(diff) < 0.2 * edge and diff.max() < 0.5 * edge
    for c in (mixed, first):
        diff = np.linalg.norm(c.deformed_source - paper.deformed_source, axis=1)
        assert np.median(diff) < 0.2 * edge


def test_spread_subset_is_even_and_deterministic():
    from facedt_usd.geometry import spread_subset

    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, size=(20000, 3)) * [1, 1, 0.01]
    ids = spread_subset(p, 0.05)
    assert np.array_equal(ids, spread_subset(p, 0.05)) and np.all(np.diff(ids) > 0)
    # one point per occupied cell: 20 x 20 cells in the slab
    assert len(ids) == 400
    from scipy.spatial import cKDTree

    d, _ = cKDTree(p[ids]).query(p)
    assert d.max() < 0.05 * np.sqrt(3)  # every point has a kept one in reach
    assert np.array_equal(spread_subset(p[:50], 1e-6), np.arange(50))
    assert np.array_equal(spread_subset(p[:50], 0.0), np.arange(50))


def test_dense_target_pulls_through_a_spread_subset():
    """A target four times finer than the source: the symmetric rows use about one target
    vertex per half source edge and the fit matches the one with every target vertex."""
    src = height_grid(15, name="src")
    tgt = height_grid(57, name="tgt")
    corners = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [0, 0], [0, 1], [1, 0], [-1, 0]])
    sm, tm = _marker_pairs(src.points[:, :2], tgt.points[:, :2], corners, corners)
    cfg = CorrespondenceConfig()
    sub = build_correspondence(src, tgt, sm, tm, cfg)
    full = build_correspondence(src, tgt, sm, tm, replace(cfg, symmetric_cell=0.0))
    n_sub = sub.stats["steps"][-1]["reverse_matched"]
    n_full = full.stats["steps"][-1]["reverse_matched"]
    assert n_full == tgt.n_points and n_sub < 0.3 * n_full
    edge = 2.0 / 14
    assert np.abs(sub.deformed_source - full.deformed_source).max() < 0.05 * edge
    assert np.abs(sub.deformed_source - src.points).max() < 0.05 * edge


def test_closest_points_in_blocks_match_brute_force():
    from facedt_usd import geometry

    m = height_grid(30)
    rng = np.random.default_rng(5)
    q = rng.uniform(-1, 1, size=(geometry._BLOCK + 1000, 3)) * [1, 1, 0.3]
    cp, tri, dist = closest_points_on_mesh(q, None, m.points, m.triangles,
                                           triangle_normals(m.points, m.triangles), np.inf)
    pick = np.r_[0, geometry._BLOCK - 1, geometry._BLOCK, len(q) - 1, rng.integers(0, len(q), 30)]
    p = m.points
    for i in pick:
        all_cp = closest_on_triangles(np.repeat(q[i:i + 1], len(m.triangles), 0),
                                      p[m.triangles[:, 0]], p[m.triangles[:, 1]],
                                      p[m.triangles[:, 2]])
        best = np.linalg.norm(all_cp - q[i], axis=1).min()
        assert dist[i] == pytest.approx(best, abs=1e-9)
        assert np.linalg.norm(cp[i] - q[i]) == pytest.approx(dist[i])
