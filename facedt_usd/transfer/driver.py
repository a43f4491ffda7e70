"""The whole transfer of a shape set onto one target face: the entry the pipeline calls.

Steps of :func:`transfer_shapes` (each a function below):

1. **skin markers** — split both faces into skin and other pieces
   (:func:`~facedt_usd.transfer.pieces.split_pieces`), carry the landmark pairs onto the skins,
   drop pairs off the skin or sharing a vertex with an earlier pair;
2. **correspondence** of the skins
   (:func:`~facedt_usd.transfer.correspondence.build_correspondence`);
3. **skin transfer** — static anchors, low-motion guides, one factorization
   (:class:`~facedt_usd.transfer.solver.TransferSolver`), every shape solved;
4. **pieces** — every other target piece matched to a source piece moves rigidly
   (:func:`~facedt_usd.transfer.pieces.move_piece`), the unmatched ones follow the skin.

With the faces' 68 landmarks, the lid and lip margins of both skins are found before step 3
(:mod:`~facedt_usd.transfer.contacts`): their contact rows join the skin's system and every
shape gets a self-check (closure of each eye and of the lips against the source's, crossing).
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass

import numpy as np

from facedt_usd.config import CorrespondenceConfig, TransferConfig
from facedt_usd.errors import CorrespondenceError
from facedt_usd.geometry import first_unique_pairs, search_threads
from facedt_usd.mesh import FaceMesh, put_rows, row_norms, take_rows
from facedt_usd.transfer.contacts import (
    closure_checks,
    contact_rows,
    find_margins,
    skin_visibility,
)
from facedt_usd.transfer.correspondence import Correspondence, build_correspondence
from facedt_usd.transfer.dense import coarse_target
from facedt_usd.transfer.folds import fold_checks
from facedt_usd.transfer.pieces import (
    Pieces,
    carry,
    comoving_groups,
    follow_skin,
    low_motion_guides,
    match_pieces,
    move_piece,
    nearest_source_vertex,
    piece_fits,
    piece_triangles,
    rigid_pieces,
    source_under,
    split_pieces,
    static_anchors,
)
from facedt_usd.transfer.seal import apply_seals, find_seal_pairs, seal_checks
from facedt_usd.transfer.solver import TransferSolver

__all__ = ["TransferOutput", "transfer_shapes"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class TransferOutput:
    """Result of :func:`transfer_shapes`.

    target_offsets : (s, nt, 3) float64 (exact zeros below the sparse tolerance)
    correspondence : Correspondence of the skins (skin vertex / triangle numbering)
    pieces : list of dict, one per target piece (skin first)
    timings : dict (correspondence_s, factorize_s, solve_s, solve_s_per_shape list, pieces_s)
    stats : dict
    checks : list, one self-check dict per shape (see
        :func:`facedt_usd.transfer.contacts.closure_checks`), or None without landmarks
    seals : list, one dict per seal pair (:func:`facedt_usd.transfer.seal.seal_checks`)
    unsealed : tuple of (opening name, closing name): the source's seal pairs that the target
        could not take because its lip margins were not found (the pair is transferred without
        its seal)
    closest_source_vertex : (nt,) int64 for every target vertex, the source vertex (source
        numbering) nearest to it on the fitted source skin; -1 off the target's skin
    closest_distance : (nt,) float64 that distance (canonical units); -1 off the skin
    """

    target_offsets: np.ndarray
    correspondence: Correspondence
    pieces: list
    timings: dict
    stats: dict
    checks: list | None = None
    closest_source_vertex: np.ndarray | None = None
    closest_distance: np.ndarray | None = None
    seals: list | None = None
    unsealed: tuple = ()


def _closest_on_skins(corr: Correspondence, sp_, tp_) -> tuple[np.ndarray, np.ndarray]:
    """The correspondence's closest source vertex of every target skin vertex, renumbered from
    the skin submeshes to the whole meshes: ((nt,) int64, -1 off the skin; (nt,) float64,
    -1 off the skin)."""
    nt = len(tp_.skin_index)
    vertex = np.full(nt, -1, dtype=np.int64)
    dist = np.full(nt, -1.0)
    on = tp_.skin_index >= 0
    local = tp_.skin_index[on]
    vertex[on] = sp_.skin_vertices[corr.closest_source_vertex[local]]
    dist[on] = corr.closest_distance[local]
    return vertex, dist


@dataclass(frozen=True, eq=False)
class _SkinMarkers:
    """Landmark pairs carried onto the skins: ``source`` / ``target`` (k,) skin vertex ids of
    the pairs kept, ``hold`` (k,) bool, ``dropped`` the number of duplicate pairs dropped."""

    source: np.ndarray
    target: np.ndarray
    hold: np.ndarray
    dropped: int


def _skin_markers(source, target, sm, tm, sp_: Pieces, tp_: Pieces, hold_markers):
    """Step 1: the marker pairs on the skins (pairs off the skin or duplicated dropped)."""
    names = f"{source.name} -> {target.name}"
    if (sm >= source.n_points).any() or (tm >= target.n_points).any():
        raise CorrespondenceError("marker ids out of range", prim=names)
    ok = (sm >= 0) & (tm >= 0)
    ssk = np.where(ok, sp_.skin_index[np.where(ok, sm, 0)], -1)
    tsk = np.where(ok, tp_.skin_index[np.where(ok, tm, 0)], -1)
    keep = (ssk >= 0) & (tsk >= 0)
    if (~keep & ok).any():
        log.warning("%d landmark pairs off the skin were ignored", int((~keep & ok).sum()))
    # two landmarks on one vertex (a coarse mesh, lips that touch): keep the first pair
    unique = first_unique_pairs(ssk, tsk, keep)
    dup = keep & ~unique
    if dup.any():
        log.warning("%s: %d landmark pairs share a vertex with an earlier pair; dropped",
                    names, int(dup.sum()))
    keep = unique
    hm = np.ones(len(sm), dtype=bool) if hold_markers is None else np.asarray(
        hold_markers, dtype=bool).ravel()
    if hm.shape != sm.shape:
        raise CorrespondenceError(f"hold_markers must be one flag per marker ({sm.size}), got "
                                  f"{hm.size}", prim=names)
    return _SkinMarkers(ssk[keep], tsk[keep], hm[keep], int(dup.sum()))


def _worn_pieces(mesh: FaceMesh, pieces: Pieces, worn) -> list[bool]:
    """Per piece of ``pieces.others``: worn (one of its vertices among ``worn`` (k,) ids;
    ``()`` = none)."""
    ids = np.asarray(worn, dtype=np.int64).ravel()
    ids = ids[(ids >= 0) & (ids < mesh.n_points)]
    flag = np.zeros(mesh.n_points, dtype=bool)
    flag[ids] = True
    return [bool(flag[o].any()) for o in pieces.others]


def _skin_margins(mesh: FaceMesh, pieces: Pieces, landmarks, tcfg: TransferConfig, worn):
    """Margins of a skin from the face's (68,) landmark ids (face numbering), or {}; ``worn``
    per piece of ``pieces.others`` (:func:`_worn_pieces`): such a piece hides no margin."""
    if landmarks is None:
        return {}
    ids = np.asarray(landmarks, dtype=np.int64).ravel()
    if ids.shape != (68,):
        return {}
    ok = (ids >= 0) & (ids < len(pieces.skin_index))
    skin_ids = np.where(ok, pieces.skin_index[np.where(ok, ids, 0)], -1)
    draw = np.ones(len(mesh.triangles), dtype=bool)
    comp = mesh.triangle_components
    closed = np.ones(int(mesh.components.max()) + 1, dtype=bool)
    closed[mesh.components[mesh.boundary_edges.ravel()]] = False
    for other, off in zip(pieces.others, worn):
        c = mesh.components[other[0]]
        if off or not closed[c]:
            draw[comp == c] = False
    vis = skin_visibility(mesh, pieces.skin_vertices, draw, mesh.points[ids[ok]],
                          tcfg.contact_view)
    return find_margins(pieces.skin, skin_ids, tcfg.contact_pairs, visible=vis,
                        band=tcfg.contact_band, hidden=tcfg.contact_band_hidden,
                        lid_paths=tcfg.contact_lid_paths, crease=tcfg.contact_lid_crease,
                        lip_cover=tcfg.seal_cover)


def _skin_solver(source, sp_: Pieces, tp_: Pieces, corr: Correspondence, skin_offs,
                 tcfg: TransferConfig, rows=None, under=None, operator=None, nearest=None):
    """The skin's solver for the shapes ``skin_offs`` (s, ns_skin, 3): their static anchors,
    low-motion guides, one factorization. ``under`` / ``nearest``: the :func:`source_under` /
    :func:`nearest_source_vertex` of this correspondence when already found, ``operator``: the
    target skin's :class:`~facedt_usd.transfer.solver.TargetOperator` when a solver already
    built it (the seal's second solver reuses the first's). Returns (solver, anchors, guides,
    factorize s)."""
    static_tol = tcfg.sparse_tolerance * source.face_size
    if under is None:
        under = source_under(sp_.skin, tp_.skin, corr.deformed_source)
    anchors = static_anchors(sp_.skin, tp_.skin, corr.triangle_pairs, skin_offs, static_tol,
                             corr.deformed_source, under, tcfg, nearest)
    if rows is not None and len(rows):
        # a vertex a lid or lip row holds is not a static anchor: held at rest it would leave
        # the row unmet (an anime head's lips, narrower than the source's, lie partly under
        # source skin that the closing shape does not move)
        anchors = np.setdiff1d(anchors, np.unique(rows.target.indices))
    guides = low_motion_guides(sp_.skin, skin_offs, under, anchors,
                               tcfg.guide_limit * source.face_size, tcfg.guide_weight)
    t1 = time.perf_counter()
    ts = TransferSolver(sp_.skin, tp_.skin, corr.triangle_pairs, anchors, tcfg.solver, guides,
                        tcfg.regularization, rows, tcfg.contact_weight, operator, tcfg.threads)
    return ts, anchors, guides, time.perf_counter() - t1


def _transfer_skin(source, sp_: Pieces, tp_: Pieces, corr: Correspondence, skin_offs,
                   tcfg: TransferConfig, progress, timings, rows=None, under=None,
                   nearest=None):
    """Step 3: anchors, guides, one factorization, every shape. Returns (skin offsets
    (s, nt_skin, 3), solver, anchors, guides)."""
    ts, anchors, guides, timings["factorize_s"] = _skin_solver(source, sp_, tp_, corr,
                                                               skin_offs, tcfg, rows, under,
                                                               nearest=nearest)
    t2 = time.perf_counter()
    skin_t = ts.solve_offsets(skin_offs, progress)
    timings["solve_s"] = time.perf_counter() - t2
    timings["solve_s_per_shape"] = list(ts.timings.get("solve_s_per_shape", []))
    return skin_t, ts, anchors, guides


class _PieceTriangles:
    """The triangles of a mesh grouped by component once, so each piece's
    :func:`~facedt_usd.transfer.pieces.piece_triangles` scans its own components' triangles
    (the same rows in the same order) instead of the whole mesh: 1.3 of the 7.5 s of the pieces
    on a 548k-vertex head with 39 pieces."""

    def __init__(self, mesh: FaceMesh):
        self.mesh = mesh
        comp = mesh.triangle_components
        self.order = np.argsort(comp, kind="stable")
        self.sorted = comp[self.order]

    def of(self, ids: np.ndarray) -> np.ndarray:
        """(t', 3) the piece's triangles, renumbered in the order of ``ids`` (p,)."""
        comps = np.unique(self.mesh.components[np.asarray(ids, dtype=np.int64)])
        lo = np.searchsorted(self.sorted, comps, side="left")
        hi = np.searchsorted(self.sorted, comps, side="right")
        rows = np.sort(np.concatenate([self.order[a:b] for a, b in zip(lo, hi)]))
        if len(rows) == 0:
            return np.zeros((0, 3), dtype=np.int64)
        return piece_triangles(self.mesh.triangles[rows], ids)


def _transfer_pieces(source, target, sp_: Pieces, tp_: Pieces, corr, offs, skin_t, out,
                     tcfg: TransferConfig, source_labels, target_labels, worn):
    """Step 4: every other target piece, rigidly with its matched source piece, following
    the skin, or still (a worn piece: ``worn`` = (source, target) flags per piece); fills
    ``out`` (s, nt, 3) and returns the piece reports and the matches."""
    report = []

    @functools.cache
    def fits():  # every source piece's best fit, once, only when a rule needs it
        return piece_fits(source.points, sp_.others, offs)

    def groups():
        return comoving_groups(source.points, sp_.others, offs,
                               tcfg.piece_group_gap * source.face_size,
                               tcfg.piece_group_tolerance, fits())

    def rigid():
        return rigid_pieces(source.points, sp_.others, offs, tcfg.rigid_tolerance, fits())

    match, how = match_pieces(source, sp_, target, tp_, corr, source_labels, target_labels,
                              exclude=worn, groups=groups, rigid=rigid,
                              on_skin=tcfg.piece_on_skin,
                              hair=tuple(h.strip().lower() for h in
                                         tcfg.skin_hair_names.split(",") if h.strip()))

    def to_target(p):
        return carry(p, sp_.skin.points, corr.deformed_source)

    s_tris, t_tris = _PieceTriangles(source), _PieceTriangles(target)
    following = []  # the pieces that follow the skin, moved together after the loop
    for i, ids in enumerate(tp_.others):
        js = match[i]
        entry = {"piece": f"component@{int(ids[0])}", "target_vertices": int(len(ids)),
                 "source_piece": f"component@{int(sp_.others[js[0]][0])}" if js else None,
                 "matched_by": how[i] or None}
        if len(js) > 1:
            entry["source_group"] = [f"component@{int(sp_.others[j][0])}" for j in js]
        if worn[1][i]:
            rule, moved = "still", np.zeros((len(out), len(ids), 3))
            entry["worn"] = True
        elif js:
            sids = np.concatenate([sp_.others[j] for j in js])
            moved, rule, rel = move_piece(source.points[sids], offs[:, sids],
                                          target.points[ids], tcfg.rigid_tolerance, to_target,
                                          s_tris.of(sids), t_tris.of(ids),
                                          tcfg.piece_part_share, how[i] == "inside")
            entry["rigid_residual"] = rel
        else:
            rule, moved = "follow_skin", None
            following.append(ids)
        if moved is not None:
            for k in range(len(out)):  # out[:, ids] = moved, the rows moved as blocks
                put_rows(out[k], ids, moved[k])
        entry["rule"] = rule
        report.append(entry)
    if following:  # one query for every such piece (a groom of cards is thousands of them):
        # each vertex's motion is its own k nearest skin vertices', the same numbers as piece
        # by piece
        ids = np.concatenate(following)
        moved = follow_skin(target.points, tp_.skin.points, skin_t, ids)
        for k in range(len(out)):
            put_rows(out[k], ids, moved[k])
    return report, match


def _add_folds(checks: list, folds: list) -> None:
    """Put each shape's fold figures (:func:`~facedt_usd.transfer.folds.fold_checks`) into its
    self-check, a folded shape's warning with the others."""
    for check, fold in zip(checks, folds):
        warning = fold.pop("warning")
        check["folds"] = fold
        if warning:
            check["warnings"].append(warning)
            check["status"] = "warning"


def transfer_shapes(
    source: FaceMesh, target: FaceMesh, source_markers: np.ndarray, target_markers: np.ndarray,
    source_offsets: np.ndarray, config: CorrespondenceConfig | None = None,
    transfer_config: TransferConfig | None = None, progress=None,
    hold_markers: np.ndarray | None = None, source_labels=None, target_labels=None,
    landmarks=None, mm_per_unit: float = 1.0, shapes=None, worn=None,
) -> TransferOutput:
    """The whole transfer of a shape set onto one target face.

    source, target : FaceMesh in one canonical space (source aligned onto the target).
    source_markers, target_markers : (k,) int landmark vertex ids (-1 = unused).
    source_offsets : (s, ns, 3) float canonical-space deltas of the source shapes.
    config : CorrespondenceConfig; transfer_config : TransferConfig (solver, sparse tolerance:
        offsets shorter than it × target.face_size become exact zeros, anchors, guides, rigid
        pieces).
    progress : callable(stage, done, total), optional.
    hold_markers : (k,) bool, optional
        Per marker: held to the end of the correspondence fit (default all) or released in
        its last steps (see ``CorrespondenceConfig.marker_release``).
    source_labels, target_labels : (n,) per-vertex part names, optional
        Pieces named alike on both faces are matched by name (:func:`match_pieces`).
    landmarks : ((68,) int, (68,) int), optional
        The source's and the target's landmark vertex ids (-1 = none): their eye and inner-lip
        points find the margins for the contact rows and the self-checks.
    mm_per_unit : float
        Millimetres per canonical unit of the target (the self-checks' crossing depth).
    shapes : sequence of (name, weight), optional
        Per offsets row: the blend shape's name and weight (1 = the shape, else an inbetween's
        weight; name None = a point-cache frame); default every row a shape named ``#row``.
        The seal pairs (:mod:`~facedt_usd.transfer.seal`) pair full shapes.
    worn : ((k,) int, (k,) int), optional
        The source's and the target's vertex ids of pieces worn on the face
        (:attr:`LandmarkResult.worn`: a lens, a rim): they hide no lid margin, are matched to
        no piece, and a target's stays still in every shape (rule ``"still"``).
    """
    cfg = config or CorrespondenceConfig()
    tcfg = transfer_config or TransferConfig()
    offs = np.asarray(source_offsets, dtype=np.float64)
    if offs.ndim != 3 or offs.shape[1:] != (source.n_points, 3):
        raise CorrespondenceError(
            f"source offsets must be (s, {source.n_points}, 3), got {offs.shape}",
            prim=source.name)
    sm = np.asarray(source_markers, dtype=np.int64).ravel()
    tm = np.asarray(target_markers, dtype=np.int64).ravel()
    if sm.shape != tm.shape:
        raise CorrespondenceError(f"{sm.size} source markers but {tm.size} target markers",
                                  prim=f"{source.name} -> {target.name}")
    with search_threads(tcfg.threads):
        dense = None
        if tcfg.dense_from > 0 and target.n_points > tcfg.dense_min_vertices:
            n_src = split_pieces(source, sm, tcfg.weld_tolerance).skin.n_points
            dense = coarse_target(target, tm, n_src, tcfg)
        if dense is None:
            return _transfer_checked(source, target, sm, tm, offs, cfg, tcfg, progress,
                                     hold_markers, source_labels, target_labels, landmarks,
                                     mm_per_unit, shapes, worn)
        lms = None if landmarks is None else (landmarks[0], dense.ids(landmarks[1]))
        wrn = None if worn is None else (worn[0], dense.ids(worn[1]))
        out = _transfer_checked(source, dense.mesh, sm, dense.ids(tm), offs, cfg, tcfg,
                                progress, hold_markers, source_labels,
                                dense.labels(target_labels), lms, mm_per_unit, shapes, wrn)
        return dense.fine_output(out)


def _transfer_checked(source, target, sm, tm, offs, cfg, tcfg, progress, hold_markers,
                      source_labels, target_labels, landmarks, mm_per_unit,
                      shapes, worn=None) -> TransferOutput:
    """:func:`transfer_shapes` on checked inputs (sm, tm (k,) int64; offs (s, ns, 3))."""
    timings: dict = {}
    t0 = time.perf_counter()
    sp_ = split_pieces(source, sm, tcfg.weld_tolerance)
    tp_ = split_pieces(target, tm, tcfg.weld_tolerance)
    mk = _skin_markers(source, target, sm, tm, sp_, tp_, hold_markers)
    corr = build_correspondence(sp_.skin, tp_.skin, mk.source, mk.target, cfg, progress,
                                solver=tcfg.solver, hold=mk.hold)
    timings["correspondence_s"] = time.perf_counter() - t0

    skin_offs = offs[:, sp_.skin_vertices]
    t1 = time.perf_counter()
    s_lm, t_lm = landmarks if landmarks is not None else (None, None)
    s_ids, t_ids = worn if worn is not None else ((), ())
    s_worn, t_worn = _worn_pieces(source, sp_, s_ids), _worn_pieces(target, tp_, t_ids)
    s_mg = _skin_margins(source, sp_, s_lm, tcfg, s_worn)
    t_mg = _skin_margins(target, tp_, t_lm, tcfg, t_worn) if s_mg else {}
    floors = (tcfg.contact_gap_floor_eyes, tcfg.contact_gap_floor_lips)
    rows = contact_rows(s_mg, t_mg, sp_.skin.n_points, tp_.skin.n_points, floors,
                        tcfg.contact_band_weight,
                        tuple(r.strip() for r in tcfg.contact_regions.split(",")), skin_offs,
                        tcfg.contact_absolute,
                        (tcfg.contact_absolute_from, tcfg.contact_absolute_full))
    timings["contacts_s"] = time.perf_counter() - t1
    # the source point under every target skin vertex and its nearest fitted source vertex:
    # one search each for both skin solvers
    under = source_under(sp_.skin, tp_.skin, corr.deformed_source)
    nearest = nearest_source_vertex(sp_.skin, tp_.skin, corr.deformed_source)
    skin_t, ts, anchors, guides = _transfer_skin(source, sp_, tp_, corr, skin_offs, tcfg,
                                                 progress, timings, rows, under, nearest)
    t4 = time.perf_counter()
    rows_of = list(shapes) if shapes is not None else [(f"#{k}", 1.0) for k in range(len(offs))]

    def seal_solver(r, offsets):
        return _skin_solver(source, sp_, tp_, corr, offsets, tcfg, r, under, ts.operator,
                            nearest)[0]

    seal_pairs = apply_seals(s_mg, t_mg, skin_offs, skin_t, rows_of, tcfg, seal_solver,
                             source.name) if t_mg else []
    unsealed = ()
    if ("lips" in s_mg and "lips" not in t_mg and landmarks is not None
            and tcfg.contact_weight > 0 and tcfg.seal_pairs.strip()):
        # the source seals its lips in these pairs and the target cannot: said, not silent
        unsealed = tuple((p.opening_name, p.closing_name) for p in find_seal_pairs(
            s_mg["lips"], skin_offs, rows_of, tcfg.seal_pairs, tcfg.seal_opening,
            tcfg.seal_residual, source.name))
    timings["seal_s"] = time.perf_counter() - t4
    checks = seals = None
    if landmarks is not None:
        checks = closure_checks(s_mg, t_mg, skin_offs, skin_t, mm_per_unit, floors,
                                tcfg.check_tolerance, tcfg.check_max_crossing_mm,
                                tcfg.check_dense_band)
        seals = seal_checks(s_mg["lips"], t_mg["lips"], seal_pairs, skin_offs, skin_t,
                            mm_per_unit, tcfg.check_max_crossing_mm, tcfg.seal_mode,
                            (tcfg.seal_open_from, tcfg.seal_open_full),
                            tcfg.seal_closed_floor) if seal_pairs else []
        _add_folds(checks, fold_checks(sp_.skin, tp_.skin, skin_offs, skin_t,
                                       ratio=tcfg.check_fold_ratio,
                                       slack=tcfg.check_fold_slack))
    t3 = time.perf_counter()
    out = np.zeros((len(offs), target.n_points, 3))
    sv = tp_.skin_index >= 0
    skin_of = tp_.skin_index[sv]
    sv_ids = np.flatnonzero(sv)
    for k in range(len(out)):  # one shape at a time: no (s, skin, 3) gathered copy
        put_rows(out[k], sv_ids, take_rows(skin_t[k], skin_of))
    report = [{"piece": "skin", "target_vertices": int(sv.sum()), "rule": "transfer",
               "source_vertices": int((sp_.skin_index >= 0).sum()),
               "anchors": int(len(anchors)), "guided": int(len(guides[0])),
               "contacts": int(ts.stats["contacts"]),
               "contact_regions": sorted(rows.regions) if rows is not None else [],
               "margins": {k: m.kind for k, m in sorted(t_mg.items())}}]
    pieces, match = _transfer_pieces(source, target, sp_, tp_, corr, offs, skin_t, out, tcfg,
                                     source_labels, target_labels, (s_worn, t_worn))
    report += pieces
    timings["pieces_s"] = time.perf_counter() - t3
    for k in range(len(out)):  # one shape at a time: no (s, nt) temporaries
        out[k][row_norms(out[k]) < tcfg.sparse_tolerance * target.face_size] = 0.0
    stats = {"correspondence": corr.stats, "transfer": ts.stats,
             "dropped_duplicate_markers": mk.dropped,
             "matched_pieces": int(sum(len(m) > 0 for m in match)),
             "target_pieces": len(tp_.others), "source_pieces": len(sp_.others)}
    timings["total_s"] = time.perf_counter() - t0
    closest, dist = _closest_on_skins(corr, sp_, tp_)
    return TransferOutput(out, corr, report, timings, stats, checks, closest, dist, seals,
                          unsealed)
