"""Benchmark: ICT identity A -> identity B (full resolution and re-meshed), all 57 shapes.

Run:  python tests/bench/transfer.py [--res full,10k,3k,50k] [--baseline 6] [--solver auto]

Prints per target: per-shape mean/max skin error in mm against ground truth (B + the same ICT
delta, sampled at the target's vertices), eyeBlink lid gaps, jawOpen+mouthClose lip gap, the
largest displacement of the vertices the ground truth keeps still (back of head, neck, ears),
the eyeLook eyeball rotation error, the times of the stages and the peak memory, and a baseline
that re-solves every shape from scratch (factor + solve per shape, SuperLU) side by side.

The landmark source is a function argument of :func:`run` (``landmarks(target_name, points,
gt_ids) -> ids``); the default maps ICT's ground-truth landmark ids to the nearest vertex.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from facedt_usd.config import Config, CorrespondenceConfig, LandmarkConfig  # noqa: E402
from facedt_usd.frame import canonical_frame, frontal_turn  # noqa: E402
from facedt_usd.mesh import FaceMesh  # noqa: E402
from facedt_usd.transfer import (  # noqa: E402
    TransferSolver,
    align_similarity,
    kabsch,
    split_pieces,
    transfer_shapes,
)
from facedt_usd.transfer.sparse import available_solvers  # noqa: E402

SHARED = Path(os.environ.get("FACEDT_SHARED_DATA", ROOT / ".." / "shared" / "data"))
SKIN_END = 11248  # Face + HeadAndNeck vertices of ICT: the skin the errors are measured on


def load_ict():
    d = np.load(SHARED / "ict-facekit" / "ict_facekit.npz")
    return {k: d[k] for k in d.files}


def identity(d, seed):
    w = np.random.default_rng(seed).normal(size=len(d["identity_modes"]))
    return d["neutral"].astype(np.float64) + np.tensordot(w, d["identity_modes"].astype(
        np.float64), 1)


# ---------------------------------------------------------------------------- re-meshing


def _bary(p, a, b, c):
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.c_[1 - v - w, v, w]


def _decimate(points, t0, target):
    """Quadric decimation of the triangles ``t0`` (t, 3) to ``target`` vertices, the new
    vertices projected back onto the original surface: (p (m, 3), faces (f, 3) in 0..m-1,
    sampled triangles (m, 3) ids into ``points``, barycentric weights (m, 3))."""
    import fast_simplification

    used0 = np.unique(t0)
    red = 1.0 - target / len(used0)
    p0, f0, coll = fast_simplification.simplify(
        points.astype(np.float64), t0.astype(np.int64), target_reduction=red,
        return_collapses=True)
    _, f_r, mapping = fast_simplification.replay_simplification(
        points.astype(np.float32), t0.astype(np.int32), coll)
    p0 = np.asarray(p0, dtype=np.float64)
    assert len(np.asarray(f_r)) == len(f0), "replay does not reproduce the decimation"
    # project each new vertex onto B, among the original triangles around the vertices
    # that collapsed into it (a plain closest point can jump across the lips' slit)
    mapping = np.asarray(mapping, dtype=np.int64)
    cand_v = np.repeat(np.arange(len(t0)), 3)
    cand_new = mapping[t0.ravel()]
    key = np.unique(np.c_[cand_new, cand_v], axis=0)
    key = key[(key[:, 0] >= 0) & (key[:, 0] < len(p0))]
    from facedt_usd.geometry import closest_on_triangles

    tt_all = t0[key[:, 1]]
    q = p0[key[:, 0]]
    cpk = closest_on_triangles(q, points[tt_all[:, 0]], points[tt_all[:, 1]],
                                points[tt_all[:, 2]])
    dk = np.linalg.norm(cpk - q, axis=1)
    order = np.lexsort((dk, key[:, 0]))
    first = order[np.r_[True, key[order[1:], 0] != key[order[:-1], 0]]]
    assert len(first) == len(p0), "a decimated vertex has no source triangle"
    cp = cpk[first]
    tt = tt_all[first]
    w = np.clip(_bary(cp, points[tt[:, 0]], points[tt[:, 1]], points[tt[:, 2]]), 0, 1)
    w /= w.sum(1, keepdims=True)
    return cp, np.asarray(f0, dtype=np.int64), tt, w


def _sampling(ids, w, n):
    """(n', n) csr of a sampling given as (n', k) vertex ids and weights."""
    import scipy.sparse as sp

    r = np.repeat(np.arange(len(ids)), ids.shape[1])
    return sp.csr_matrix((w.ravel(), (r, ids.ravel())), shape=(len(ids), n))


def remesh(points, triangles, comp0_vertices, mode, pieces=()):
    """Re-mesh ICT component 0 (skin) and the vertex sets ``pieces`` ((k,) ids each, decimated
    to 40 % of their vertices); other pieces keep their topology.

    Returns new points (n', 3), triangles (t', 3), and the sampling of B: (n', 3) vertex ids
    and (n', 3) barycentric weights (ground truth = weights · (B + delta)[ids]).
    """
    in0 = np.zeros(len(points), dtype=bool)
    in0[comp0_vertices] = True
    t0 = triangles[in0[triangles[:, 0]]]
    rest_t = triangles[~in0[triangles[:, 0]]]
    if mode == "200k":  # two levels of midpoint subdivision (16x the skin's triangles)
        p1, t1, i1, w1 = remesh(points, triangles, comp0_vertices, "50k")
        n1 = len(p1)
        s1 = _sampling(i1, w1, len(points))
        in1 = np.zeros(n1, dtype=bool)
        in1[comp0_vertices] = True
        in1[len(points):] = True  # the first level's midpoints are skin too
        p2, t2, i2, w2 = remesh(p1, t1, np.flatnonzero(in1), "50k")
        s2 = _sampling(i2, w2, n1) @ s1  # (n2, n0): composed linear maps
        s2 = s2.tocsr()
        width = int(np.diff(s2.indptr).max())
        ids = np.zeros((len(p2), width), dtype=np.int64)
        w = np.zeros((len(p2), width))
        for r in range(len(p2)):
            a, b = s2.indptr[r], s2.indptr[r + 1]
            ids[r, :b - a], w[r, :b - a] = s2.indices[a:b], s2.data[a:b]
        return p2, t2, ids, w
    if mode == "50k":  # midpoint subdivision: new vertices lie on B's surface exactly
        e = np.sort(np.concatenate([t0[:, [0, 1]], t0[:, [1, 2]], t0[:, [2, 0]]]), axis=1)
        ue, inv = np.unique(e, axis=0, return_inverse=True)
        inv = inv.ravel()
        m = len(t0)
        mid = len(points) + np.arange(len(ue))
        ab, bc, ca = mid[inv[:m]], mid[inv[m:2 * m]], mid[inv[2 * m:]]
        a, b, c = t0.T
        new_t0 = np.concatenate([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc],
                                 np.c_[ab, bc, ca]])
        pts = np.vstack([points, points[ue].mean(1)])
        ids = np.vstack([np.repeat(np.arange(len(points))[:, None], 3, 1),
                         np.c_[ue, ue[:, :1]]])
        w = np.vstack([np.tile([1.0, 0, 0], (len(points), 1)),
                       np.tile([0.5, 0.5, 0], (len(ue), 1))])
        tri = np.vstack([new_t0, rest_t])
        return pts, tri, ids, w
    # quadric decimation of the skin (and of the listed pieces)
    parts = [(t0, {"10k": 10000, "3k": 3000}[mode])]
    taken = in0.copy()
    for vs in pieces:
        sel = np.zeros(len(points), dtype=bool)
        sel[vs] = True
        sel &= ~taken
        tp = triangles[sel[triangles[:, 0]]]
        if len(tp):
            parts.append((tp, max(8, int(round(0.4 * len(np.unique(tp)))))))
            taken |= sel
    rest_t = triangles[~taken[triangles[:, 0]]]
    pts_l, tri_l, ids_l, w_l = [], [], [], []
    n = 0
    for tp, target in parts:
        cp, f, tt, wp = _decimate(points, tp, target)
        pts_l.append(cp)
        tri_l.append(f + n)
        ids_l.append(tt)
        w_l.append(wp)
        n += len(cp)
    others = np.flatnonzero(~taken)
    remap = np.full(len(points), -1)
    remap[others] = n + np.arange(len(others))
    pts = np.vstack(pts_l + [points[others]])
    ids = np.vstack(ids_l + [np.c_[others, others, others]])
    w = np.vstack(w_l + [np.tile([1.0, 0, 0], (len(others), 1))])
    tri = np.vstack(tri_l + [remap[rest_t]])
    return pts, tri, ids, w


# ---------------------------------------------------------------------------- metrics


def contact_pairs(rest, closed, movers, min_rest=0.3, max_closed=0.1):
    """Vertex pairs (i, j) that the ground truth brings together (cm thresholds)."""
    tree = cKDTree(closed)
    out = []
    for i in movers:
        for j in tree.query_ball_point(closed[i], max_closed):
            if j != i and np.linalg.norm(rest[i] - rest[j]) > min_rest:
                out.append((i, j))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


_TURNS = {"eyeLookUp": (0, -1), "eyeLookDown": (0, 1), "eyeLookIn": (1, 1),
          "eyeLookOut": (1, -1)}


def eyeball_turns(d, head, E, deg=15.0):
    """E with the eyeballs of ``head`` turned by ``deg`` in the eyeLook shapes: (57, n, 3)."""
    E = E.copy()
    rng, cn = d["component_vertex_ranges"], list(d["component_names"])
    for s, nm in enumerate(d["expression_names"]):
        key = nm[:-2]
        if key not in _TURNS:
            continue
        side = "Left" if nm.endswith("_L") else "Right"
        lo, hi = rng[cn.index(f"Eyeball{side}")]
        ids = np.arange(lo, hi + 1)
        axis, sign = _TURNS[key]
        if axis == 1 and side == "Right":
            sign = -sign
        a = np.radians(deg) * sign
        c, s_ = np.cos(a), np.sin(a)
        r = np.array([[1, 0, 0], [0, c, s_], [0, -s_, c]]) if axis == 0 else np.array(
            [[c, 0, -s_], [0, 1, 0], [s_, 0, c]])
        p = head[ids]
        ctr = p.mean(0)
        E[s, ids] = (p - ctr) @ r + ctr - p
    return E


def rot_angle(r):
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def gt_landmarks(name, points, gt_points, components=None):
    """Default landmark source: nearest target vertex of each ICT landmark position; with the
    target's vertex ``components``, a landmark whose nearest vertex lies off the skin (the
    piece most landmarks land on: on a coarse re-mesh the dense lashes and eyeballs are nearer
    to the lid landmarks than the decimated lid) takes the nearest skin vertex instead."""
    ids = cKDTree(points).query(gt_points)[1]
    if components is None:
        return ids
    comp = np.asarray(components)
    skin = np.bincount(comp[ids]).argmax()
    off = comp[ids] != skin
    if off.any():
        on = np.flatnonzero(comp == skin)
        ids = ids.copy()
        ids[off] = on[cKDTree(points[on]).query(gt_points[off])[1]]
    return ids


def jittered_landmarks(rings=1, seed=0):
    """A landmark source for the ratio column: ground truth moved ``rings`` random edges."""
    def fn(name, points, gt_points, components=None):
        ids = gt_landmarks(name, points, gt_points, components)
        return ids, rings, seed
    return fn


def detect_landmarks(mesh):
    """(68,) vertex ids (-1 = unused) of the real landmark stage on a canonical FaceMesh."""
    from facedt_usd.config import Config
    from facedt_usd.landmarks.detector import get_detector
    from facedt_usd.landmarks.locate import locate_landmarks

    cfg = Config()
    lm = locate_landmarks(mesh, mesh.points, get_detector(cfg.landmarks.detector,
                                                          cfg.landmarks.model),
                          cfg.landmarks, cfg.render)
    return np.where(lm.used, lm.vertex_ids, -1).astype(np.int64)


def _blender_frame(deg=30.0):
    """(3, 3) R: ICT's Y-up centimetres as a Blender export sees them (Z-up, front -Y), turned
    ``deg`` about the up axis; points in metres are ``0.01 * p @ R.T``."""
    to_zup = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    a = np.radians(deg)
    yaw = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    return yaw @ to_zup


def piece_errors(d, ids, w, names, to_mm, gt_mm):
    """Per ICT piece of the target (Teeth, GumsAndTongue, eyeballs): mean error in mm over the
    shapes whose ground truth moves the piece by > 0.5 mm on average, and the lower teeth's
    jawOpen travel (ours, ground truth)."""
    rng = d["component_vertex_ranges"]
    cn = list(d["component_names"])
    out = {}
    for piece in ("Teeth", "GumsAndTongue", "EyeballLeft", "EyeballRight"):
        lo, hi = rng[cn.index(piece)]
        sel = ((ids >= lo) & (ids <= hi) | (w == 0)).all(1)
        if not sel.any():
            continue
        gm = np.linalg.norm(gt_mm[:, sel], axis=-1).mean(1)
        err = np.linalg.norm(to_mm[:, sel] - gt_mm[:, sel], axis=-1)
        mv = np.flatnonzero(gm > 0.5)
        if not len(mv):
            continue
        worst = int(mv[np.argmax(err[mv].mean(1))])
        out[piece] = {"vertices": int(sel.sum()), "shapes": int(len(mv)),
                      "mean_mm": float(err[mv].mean()), "worst_shape": names[worst],
                      "worst_mean_mm": float(err[worst].mean()),
                      "max_mm": float(err[mv].max())}
        if piece == "Teeth" and "jawOpen" in names:
            j = names.index("jawOpen")
            lower = sel.copy()
            lower[sel] = np.linalg.norm(gt_mm[j, sel], axis=-1) > 1.0
            if lower.any():
                out[piece]["jawOpen_lower_travel_mm"] = (
                    float(np.linalg.norm(to_mm[j, lower], axis=-1).mean()),
                    float(np.linalg.norm(gt_mm[j, lower], axis=-1).mean()))
    return out


def _transfer_options(items) -> dict:
    """["dense_from=8", ...] -> {"transfer.dense_from": "8", ...} for ``Config.from_dict``
    (which checks and types them as ``--set`` does)."""
    out = {}
    for kv in items:
        k, _, v = kv.partition("=")
        k = k.strip()
        out[k if k.startswith("transfer.") else f"transfer.{k}"] = v.strip()
    return out


def run(res, landmarks=gt_landmarks, solver="auto", baseline=6, seeds=(1, 2),
        detected=False, blender=False, options=None):
    """One target; ``blender``: the teeth and gums/tongue pieces decimated too (40 %) and the
    target given in metres, Z-up, turned 30° about its up axis (a Blender export)."""
    d = load_ict()
    names = list(d["expression_names"])
    fc, fi = d["face_vertex_counts"], d["face_vertex_indices"]
    lm = d["landmarks68"].astype(np.int64)
    E = d["expression_modes"].astype(np.float64)
    A, B = identity(d, seeds[0]), identity(d, seeds[1])
    # ICT's eyeLook shapes leave the eyeballs still (its rig turns them separately): add a
    # 15° eyeball turn to them, about each head's own eyeball centre, so the rigid-piece rule
    # can be measured; the ground truth of B turns B's eyeballs the same way
    E_src, E = eyeball_turns(d, A, E), eyeball_turns(d, B, E)
    b_full = FaceMesh(B, fc, fi, "B")
    comp = b_full.components
    comp0 = np.flatnonzero(comp == comp[lm[0]])
    if res == "full":
        pts, tri = B, b_full.triangles
        ids = np.repeat(np.arange(len(B))[:, None], 3, 1)
        w = np.tile([1.0, 0, 0], (len(B), 1))
    else:
        pieces = ()
        if blender:
            rng, cn = d["component_vertex_ranges"], list(d["component_names"])
            pieces = [np.arange(rng[cn.index(k)][0], rng[cn.index(k)][1] + 1)
                      for k in ("Teeth", "GumsAndTongue")]
        pts, tri, ids, w = remesh(B, b_full.triangles, comp0, res, pieces)
    tgt_local = FaceMesh.from_triangles(pts, tri, name=f"B_{res}")
    gt_rest = (w[:, :, None] * B[ids]).sum(1)
    gt_off = (w[None, :, :, None] * E[:, ids]).sum(2)  # (s, nt, 3) cm
    got = landmarks(tgt_local.name, tgt_local.points, B[lm], tgt_local.components)
    if isinstance(got, tuple):  # jittered: walk random edges from the ground-truth ids
        ids0, rings, seed = got
        rng_ = np.random.default_rng(seed)
        adj = tgt_local.adjacency
        cur = np.asarray(ids0, dtype=np.int64).copy()
        for _ in range(rings):
            for k in range(len(cur)):
                nb = adj[cur[k]].indices
                cur[k] = nb[rng_.integers(len(nb))]
        got = cur
    t_lm = np.asarray(got, dtype=np.int64)

    rot = _blender_frame() if blender else np.eye(3)
    pts_in = 0.01 * pts @ rot.T if blender else pts
    fa = canonical_frame(A)
    fb = canonical_frame(pts_in, up_axis="Z") if blender else canonical_frame(pts)
    ac, bc = fa.to_canonical(A), fb.to_canonical(pts_in)
    square = np.eye(3)  # as the pipeline does: a target turned about its up axis squared up
    turn = frontal_turn(bc, t_lm)
    if turn is not None and abs(turn[0]) > LandmarkConfig().frontal_turn_min_deg:
        square = turn[1]
        bc = bc @ square
    s_lm = lm
    if detected:  # the real landmark stage on both canonical heads
        s_lm = detect_landmarks(FaceMesh(ac, fc, fi, "A"))
        t_lm = detect_landmarks(FaceMesh.from_triangles(bc, tri, name=tgt_local.name))
    use = (s_lm >= 0) & (t_lm >= 0)
    m = align_similarity(ac[s_lm[use]], bc[t_lm[use]])
    ac = ac @ m[:3, :3] + m[3, :3]
    lin = fa.matrix[:3, :3] @ m[:3, :3]
    offs = np.einsum("snj,jk->snk", E_src, lin)
    src = FaceMesh(ac, fc, fi, "A")
    tgt = FaceMesh.from_triangles(bc, tri, name=tgt_local.name)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    # as the pipeline does (correspondence.hold_markers = "authored"): ground-truth ids are held
    # through the fit, detected ones released after the first fit
    out = transfer_shapes(src, tgt, np.where(use, s_lm, -1), np.where(use, t_lm, -1), offs,
                          CorrespondenceConfig(),
                          dataclasses.replace(Config.from_dict(options).transfer, solver=solver),
                          hold_markers=np.full(len(use), not detected),
                          landmarks=(s_lm, t_lm))  # the lid contacts, as the pipeline does
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    to = np.einsum("snk,kj->snj", out.target_offsets @ square.T,
                   np.linalg.inv(fb.matrix[:3, :3]))
    if blender:  # back to the ground truth's centimetres, Y-up
        to = to @ rot / 0.01
    to_mm, gt_mm = to * 10.0, gt_off * 10.0

    skin = (ids < SKIN_END).all(1) & (w.sum(1) > 0)
    err = np.linalg.norm(to_mm - gt_mm, axis=-1)[:, skin]
    gtn = np.linalg.norm(gt_mm, axis=-1)
    still = (gtn.max(0) < 1e-4) & skin  # vertices no shape moves in the ground truth
    # ... and those of them at least 10 mm from any vertex the ground truth moves by > 0.01 mm
    # (ICT's back of head has 5-10 mm edges: a still vertex may be one edge from a moving one)
    mov_pts = gt_rest[gtn.max(0) > 0.01] * 10
    far = np.zeros_like(still)
    if len(mov_pts):
        far[still] = cKDTree(mov_pts).query(gt_rest[still] * 10)[0] > 10.0
    moving = gtn[:, skin] > 0.1
    rel = np.array([np.linalg.norm((to_mm - gt_mm)[s][skin][moving[s]]) /
                    max(np.linalg.norm(gt_mm[s][skin][moving[s]]), 1e-12)
                    for s in range(len(names))])
    rows = []
    for s, nm in enumerate(names):
        rows.append((nm, err[s].mean(), err[s].max(), rel[s]))

    tri_all = tgt.triangles
    inc = None

    def surface_gap(pos, rest_mm, pr):
        """Per lid/lip vertex i: distance to the surface around its partners (1-ring of j),
        and its signed version (negative = crossed: on the other side than at rest)."""
        nonlocal inc
        import scipy.sparse as sps

        from facedt_usd.geometry import barycentric as _bary
        from facedt_usd.geometry import closest_on_triangles
        if inc is None:
            inc = sps.csr_matrix((np.ones(tri_all.size), (tri_all.ravel(), np.repeat(
                np.arange(len(tri_all)), 3))), shape=(len(pos), len(tri_all)))
        sub = inc[pr[:, 1]].tocoo()
        vi, tr = pr[sub.row, 0], sub.col
        cp = closest_on_triangles(pos[vi], *(pos[tri_all[tr, k]] for k in range(3)))
        dist = np.linalg.norm(cp - pos[vi], axis=1)
        bw = _bary(cp, *(pos[tri_all[tr, k]] for k in range(3)))
        cp0 = (bw[:, :, None] * rest_mm[tri_all[tr]]).sum(1)
        side = np.sign(((pos[vi] - cp) * (rest_mm[vi] - cp0)).sum(1))
        order = np.lexsort((dist, vi))
        first = order[np.r_[True, vi[order[1:]] != vi[order[:-1]]]]
        return dist[first], (side * dist)[first]

    def gap(shape_ids, region):
        closed_gt = gt_rest * 10 + gt_mm[shape_ids].sum(0)
        rest_mm = gt_rest * 10
        mv = np.flatnonzero(region & (np.linalg.norm(gt_mm[shape_ids].sum(0), axis=1) > 2.0))
        pr = contact_pairs(rest_mm, closed_gt, mv, min_rest=3.0, max_closed=1.0)
        if len(pr) == 0:
            return {"n": 0}
        got = rest_mm + to_mm[shape_ids].sum(0)
        dg = np.linalg.norm(got[pr[:, 0]] - got[pr[:, 1]], axis=1)
        dgt = np.linalg.norm(closed_gt[pr[:, 0]] - closed_gt[pr[:, 1]], axis=1)
        sg, ssg = surface_gap(got, rest_mm, pr)
        sgt, ssgt = surface_gap(closed_gt, rest_mm, pr)
        return {"n": len(pr), "vertex": float(dg.mean()), "vertex_gt": float(dgt.mean()),
                "surface": float(sg.mean()), "surface_gt": float(sgt.mean()),
                "surface_max": float(sg.max()), "cross": float(max(0.0, -ssg.min())),
                "cross_gt": float(max(0.0, -ssgt.min()))}

    x = gt_rest[:, 0]
    gaps = {
        "eyeBlink_L": gap([names.index("eyeBlink_L")], skin & (x > 0)),
        "eyeBlink_R": gap([names.index("eyeBlink_R")], skin & (x < 0)),
        "jawOpen+mouthClose": gap([names.index("jawOpen"), names.index("mouthClose")], skin),
    }
    # eyeballs: ICT EyeballLeft/Right are vertex ranges 21451..23020 / 23021..24590 of A
    rng = d["component_vertex_ranges"]
    cn = list(d["component_names"])
    eye_err = []
    for side in ("Left", "Right"):
        lo, hi = rng[cn.index(f"Eyeball{side}")]
        s_ids = np.arange(lo, hi + 1)
        t_ids = np.flatnonzero((ids[:, 0] >= lo) & (ids[:, 0] <= hi) & (w[:, 0] == 1))
        for s, nm in enumerate(names):
            if not nm.startswith("eyeLook"):
                continue
            rs, _, _ = kabsch(src.points[s_ids], src.points[s_ids] + offs[s, s_ids])
            rt, _, _ = kabsch(tgt.points[t_ids],
                              tgt.points[t_ids] + out.target_offsets[s, t_ids])
            if rot_angle(rs) > 0.5:
                eye_err.append((nm, side, rot_angle(rs), rot_angle(rt @ rs.T)))

    base = {}
    if baseline:
        sp_, tp_ = split_pieces(src, lm), split_pieces(tgt, t_lm)
        so = offs[:, sp_.skin_vertices]
        pairs = out.correspondence.triangle_pairs
        tb = time.perf_counter()
        for s in range(baseline):
            TransferSolver(sp_.skin, tp_.skin, pairs, [0], "superlu").solve_offsets(so[s])
        base["scratch_superlu_s_per_shape"] = (time.perf_counter() - tb) / baseline
        for name in available_solvers():
            tf = time.perf_counter()
            ts = TransferSolver(sp_.skin, tp_.skin, pairs, [0], name)
            f = time.perf_counter() - tf
            tsv = time.perf_counter()
            ts.solve_offsets(so)
            base[f"{name}_factor_s"] = f
            base[f"{name}_solve_s_per_shape"] = (time.perf_counter() - tsv) / len(so)
    still_worst = None
    if still.any():  # the still vertex that moves most: where it is, how far from motion
        sid = np.flatnonzero(still)
        k = int(sid[np.argmax(np.abs(to_mm[:, sid]).max(axis=(0, 2)))])
        dmov = float(cKDTree(mov_pts).query(gt_rest[k] * 10)[0]) if len(mov_pts) else np.nan
        still_worst = {"vertex": k, "mm": float(np.abs(to_mm[:, k]).max()),
                       "shape": names[int(np.argmax(np.abs(to_mm[:, k]).max(axis=1)))],
                       "mm_to_moving": dmov}
    return {
        "res": res, "target_vertices": tgt.n_points, "skin_vertices": int(skin.sum()),
        "still_worst": still_worst,
        "rows": rows, "gaps": gaps, "still_max_mm": float(np.abs(to_mm[:, still]).max())
        if still.any() else float("nan"), "still_count": int(still.sum()),
        "still_far_max_mm": float(np.abs(to_mm[:, far]).max()) if far.any() else float("nan"),
        "still_far_count": int(far.sum()),
        "eye": eye_err, "timings": out.timings, "wall": wall, "stats": out.stats,
        "pieces": out.pieces, "rss_mb": rss / 1024, "rss_delta_mb": (rss - rss0) / 1024,
        "baseline": base, "piece_err": piece_errors(d, ids, w, names, to_mm, gt_mm),
        "blender": blender,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", default="full,10k,50k",
                    help="full, 10k, 3k (quadric-decimated skin), 50k, 200k (one or two levels "
                         "of midpoint subdivision)")
    ap.add_argument("--options", nargs="*", default=[],
                    help="transfer settings, as --set takes them (e.g. dense_from=8)")
    ap.add_argument("--baseline", type=int, default=6, help="shapes for the scratch baseline")
    ap.add_argument("--solver", default="auto")
    ap.add_argument("--per-shape", action="store_true", help="print every shape's row")
    ap.add_argument("--landmarks", default="gt", choices=("gt", "detected"),
                    help="detected: also run the real landmark stage (SDM) on both heads and "
                         "print the error ratio against the ground-truth landmark run")
    ap.add_argument("--jitter", type=int, default=0,
                    help="also run with landmarks moved N random edges and print the error "
                         "ratio against the ground-truth landmark run")
    ap.add_argument("--blender", action="store_true",
                    help="also decimate the teeth and gums/tongue pieces and give the target "
                         "in metres, Z-up, turned 30 degrees (as a Blender re-mesh exports it)")
    args = ap.parse_args(argv)
    opts = _transfer_options(args.options)
    results = [run(r, solver=args.solver, baseline=args.baseline, blender=args.blender,
                   options=opts) for r in args.res.split(",")]
    if args.jitter:
        for r in results:
            j = run(r["res"], landmarks=jittered_landmarks(args.jitter), solver=args.solver,
                    baseline=0)
            a = np.array([x[1] for x in j["rows"]])
            b = np.array([x[1] for x in r["rows"]])
            ok = b > 1e-6
            r["ratio"] = (float(np.mean(a[ok] / b[ok])), float(a.mean() / b.mean()))
    if args.landmarks == "detected":
        for r in results:
            j = run(r["res"], solver=args.solver, baseline=0, detected=True)
            a = np.array([x[1] for x in j["rows"]])
            b = np.array([x[1] for x in r["rows"]])
            ok = b > 1e-6
            r["detected_ratio"] = (float(np.mean(a[ok] / b[ok])), float(a.mean() / b.mean()),
                                   [(x[0], x[1], y[1]) for x, y in zip(j["rows"], r["rows"])],
                                   j)
    for r in results:
        t = r["timings"]
        sv = r["stats"]["transfer"]
        how = " (metres, Z-up, turned, pieces decimated)" if r["blender"] else ""
        print(f"\n=== target {r['res']}{how}: {r['target_vertices']} vertices "
              f"({r['skin_vertices']} measured skin), solver {sv['solver']}, "
              f"{sv['unknowns']} unknowns, {sv['anchors']} anchors ===")
        rows = r["rows"]
        me = np.array([x[1] for x in rows])
        mx = np.array([x[2] for x in rows])
        rl = np.array([x[3] for x in rows])
        if args.per_shape:
            print(f"{'shape':18s} {'mean mm':>8s} {'max mm':>8s} {'rel':>6s}")
            for nm, a, b, c in rows:
                print(f"{nm:18s} {a:8.3f} {b:8.3f} {c:6.3f}")
        worst = np.argsort(-mx)[:5]
        print(f"skin error over 57 shapes: mean of means {me.mean():.3f} mm, worst mean "
              f"{me.max():.3f} mm, worst max {mx.max():.2f} mm ({rows[worst[0]][0]}), "
              f"relative error on moving vertices: median {np.nanmedian(rl):.3f}")
        print("  worst max:", ", ".join(f"{rows[i][0]} {mx[i]:.2f}" for i in worst))
        if "ratio" in r:
            print(f"  error ratio, landmarks moved {args.jitter} edge(s) / ground-truth ids: "
                  f"mean per shape {r['ratio'][0]:.3f}, of the overall mean {r['ratio'][1]:.3f}")
        if "detected_ratio" in r:
            dr = r["detected_ratio"]
            print(f"  error ratio, detected landmarks / ground-truth ids: mean per shape "
                  f"{dr[0]:.3f}, of the overall mean {dr[1]:.3f}; detected-run gaps "
                  + ", ".join(f"{k} {g.get('vertex', float('nan')) - g.get('vertex_gt', 0):.3f}"
                              for k, g in dr[3]["gaps"].items()))
            if args.per_shape:
                for nm, a, b in dr[2]:
                    print(f"    {nm:18s} detected {a:.3f} mm / gt ids {b:.3f} mm = "
                          f"{a / max(b, 1e-12):.2f}")
        for k, g in r["gaps"].items():
            if not g["n"]:
                print(f"  {k:20s} no ground-truth contact pairs")
                continue
            print(f"  {k:20s} vertex gap {g['vertex']:.3f} mm (ground truth {g['vertex_gt']:.3f},"
                  f" excess {g['vertex'] - g['vertex_gt']:.3f}); surface gap mean "
                  f"{g['surface']:.3f} max {g['surface_max']:.3f} mm (ground truth "
                  f"{g['surface_gt']:.3f}); crossing {g['cross']:.3f} mm (ground truth "
                  f"{g['cross_gt']:.3f}); {g['n']} pairs")
        print(f"  still vertices ({r['still_count']}): max displacement {r['still_max_mm']:.2e}"
              f" mm; those >= 10 mm from moving ones ({r['still_far_count']}): "
              f"{r['still_far_max_mm']:.2e} mm")
        if r.get("still_worst"):
            sw = r["still_worst"]
            print(f"  worst still vertex {sw['vertex']}: {sw['mm']:.3f} mm in {sw['shape']}, "
                  f"{sw['mm_to_moving']:.1f} mm from a vertex the ground truth moves > 0.01 mm")
        if r["eye"]:
            ee = np.array([e[3] for e in r["eye"]])
            print(f"  eyeLook eyeball rotation error: max {ee.max():.4f} deg over {len(ee)} "
                  f"(shape, eye) with source rotations {min(e[2] for e in r['eye']):.1f}-"
                  f"{max(e[2] for e in r['eye']):.1f} deg")
        for piece, pe in r["piece_err"].items():
            trav = pe.get("jawOpen_lower_travel_mm")
            print(f"  piece {piece:14s} ({pe['vertices']} vertices): mean error "
                  f"{pe['mean_mm']:.3f} mm over {pe['shapes']} shapes, worst shape "
                  f"{pe['worst_shape']} {pe['worst_mean_mm']:.3f} mm, max {pe['max_mm']:.2f} mm"
                  + (f"; lower teeth jawOpen travel {trav[0]:.1f} mm (ground truth "
                     f"{trav[1]:.1f})" if trav else ""))
        rules = {}
        for p in r["pieces"]:
            rules[p["rule"]] = rules.get(p["rule"], 0) + 1
        print(f"  pieces: {rules}, matched {r['stats']['matched_pieces']}/"
              f"{r['stats']['target_pieces']}")
        per = np.mean(t["solve_s_per_shape"]) * 1000
        print(f"  times: correspondence {t['correspondence_s']:.2f} s, factorize "
              f"{t['factorize_s']:.2f} s, solve {per:.1f} ms/shape (57 shapes "
              f"{t['solve_s']:.2f} s), pieces {t['pieces_s']:.2f} s, total {r['wall']:.2f} s; "
              f"peak RSS {r['rss_mb']:.0f} MB")
        b = r["baseline"]
        if b:
            line = [f"scratch SuperLU {b['scratch_superlu_s_per_shape'] * 1000:.0f} ms/shape"]
            for name in ("cholmod", "superlu"):
                if f"{name}_factor_s" in b:
                    line.append(f"{name}: factor {b[name + '_factor_s']:.2f} s + "
                                f"{b[name + '_solve_s_per_shape'] * 1000:.1f} ms/shape")
            sp = b["scratch_superlu_s_per_shape"] * 57 / (t["factorize_s"] + t["solve_s"])
            print("  baseline: " + "; ".join(line) + f"; speed-up vs scratch x{sp:.0f}")


if __name__ == "__main__":
    main()
