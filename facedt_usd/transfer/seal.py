"""Lips that seal: the shape pairs a source sums to close its mouth, and their target rows.

A source's ``jawOpen + mouthClose`` means "jaw open, lips sealed", but what "sealed" looks like
is the rig's own choice: ICT's sum does not bring its inner lip line back to rest, it presses it
6-10 mm past itself along the height (the upper lip rolls in front of the lower one); the
MakeHuman rig's sum returns its lip margins to their rest configuration (within 0.1-0.4 mm).
A faithful linear map of the source's relative lip motion (the contact rows of
:mod:`facedt_usd.transfer.contacts`) carries ICT's pressing-past over as a crossing, and the plain
gradient transfer does the same (MakeHuman: 8 mm at the rig's lip pairs). This module fixes the
sum, not each shape's look:

**Seal pairs** (found from the data, not from names). At the source's lip margin pairs
(:class:`~facedt_usd.transfer.contacts.Margins`), ``r_s`` (k, 3) is a shape's relative motion
(upper minus lower point). An *opening* shape ``i`` opens the lips by more than
``TransferConfig.seal_opening`` × the mouth width along the height (mean over the pairs; ICT's
jawOpen: 0.53); its *closing* shape ``j`` is the full shape that best cancels it,
``ρ = ‖r_i + r_j‖ / ‖r_i‖`` smallest (ICT's mouthClose: 0.28; the next best shape 0.95), accepted
when ``ρ < TransferConfig.seal_residual`` (0.5). ``TransferConfig.seal_pairs``: ``"auto"`` (the
rule above), ``""`` (off) or explicit ``"jawOpen+mouthClose,..."`` names.

**Seal rows.** Every shape but the closing one keeps the ordinary transfer (the lip rows stay
off: on MakeHuman they cost the median cosine to its rig 0.764 → 0.711). The closing shape is
solved with the lip rows on (pairs and lip bands, the contact rows' second factorization) and
their wanted relative motion set to

    C u_j = - C u_i + p M (r_i + r_j)

with ``C`` the target's lip row operator, ``u_i`` the transferred opening shape and ``p`` =
``TransferConfig.seal_press``: with ``p = 0`` (default) ``u_i + u_j`` holds the target's lips in
their rest configuration at every lip row (margins and bands), ``p = 1`` keeps the source's
sealed state mapped through the rows (ICT onto ICT-like lips). An inbetween of the closing shape
at weight ``w`` gets ``w`` × that. Each shape stays one fixed shape (sums with every other shape
are linear); point-cache frames keep the ordinary transfer.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from facedt_usd.errors import JobError
from facedt_usd.transfer.contacts import Margins, region_closure

__all__ = ["SealPair", "find_seal_pairs", "seal_bias", "seal_checks"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SealPair:
    """An opening shape and the closing shape that seals it (rows of the offsets batch).

    opening, closing : int rows; opening_name, closing_name : str; residual : float
    ``‖r_i + r_j‖ / ‖r_i‖`` over the source's lip pairs; opening_width : float the opening
    shape's mean lip opening along the height / the mouth width.
    """

    opening: int
    closing: int
    opening_name: str
    closing_name: str
    residual: float
    opening_width: float


def _parse(spec: str):
    """``"auto"`` -> "auto"; ``""`` -> []; ``"a+b, c+d"`` -> [("a", "b"), ("c", "d")]."""
    spec = spec.strip()
    if spec.lower() == "auto":
        return "auto"
    out = []
    for item in (x.strip() for x in spec.split(",")):
        if not item:
            continue
        a, sep, b = item.partition("+")
        out.append((a.strip(), b.strip()))
    return out


def _row_of(name: str, full: dict, source: str) -> int:
    if name in full:
        return full[name]
    low = {k.lower(): v for k, v in full.items()}
    if name.lower() in low:
        return low[name.lower()]
    raise JobError(f"transfer.seal_pairs names the shape {name!r}, which the source has not "
                   f"(its shapes: {', '.join(sorted(full))[:200]}); fix the names or set "
                   "transfer.seal_pairs = auto", prim=source)


def find_seal_pairs(lips: Margins, source_offsets: np.ndarray, shapes, spec: str = "auto",
                    opening: float = 0.25, residual: float = 0.5,
                    source_name: str = "") -> list:
    """The source's seal pairs (:class:`SealPair` list, opening rows ascending).

    lips : the source's lip margins; source_offsets : (c, ns, 3) skin offsets of every row;
    shapes : c (name, weight) per row (weight 1 = the shape itself, else an inbetween's weight;
    name None = a point-cache frame): only full-weight named rows pair; spec :
    ``TransferConfig.seal_pairs``; opening, residual : the thresholds of the module docstring.
    Raises JobError for an explicit name the source lacks, or a pair that is no pair.
    """
    parsed = _parse(spec)
    if parsed == []:
        return []
    full = {n: i for i, (n, w) in enumerate(shapes) if n is not None and w == 1.0}
    if not full:
        return []
    ids = np.array(sorted(full.values()))
    rel = lips.relative(np.asarray(source_offsets)[ids])  # (f, k, 3)
    norm = np.linalg.norm(rel.reshape(len(ids), -1), axis=1)
    width = (rel @ lips.height).mean(axis=1) / lips.size
    at = {int(r): k for k, r in enumerate(ids)}
    name = {i: n for n, i in full.items()}

    def rho(i, j):
        a, b = at[i], at[j]
        return float(np.linalg.norm(rel[a] + rel[b]) / max(norm[a], 1e-300))

    pairs = []
    if parsed != "auto":
        for a, b in parsed:
            if not a or not b:
                raise JobError(f"transfer.seal_pairs: {a}+{b} is not 'opening+closing'",
                               prim=source_name)
            i, j = _row_of(a, full, source_name), _row_of(b, full, source_name)
            if i == j:
                raise JobError(f"transfer.seal_pairs: {a}+{b} pairs a shape with itself",
                               prim=source_name)
            pairs.append(SealPair(i, j, name[i], name[j], rho(i, j), float(width[at[i]])))
    else:
        openers = [int(r) for r in ids if width[at[int(r)]] > opening]
        best = {}
        for i in openers:
            cands = [(rho(i, int(j)), int(j)) for j in ids if int(j) != i and int(j) not in
                     openers]
            if not cands:
                continue
            r, j = min(cands)
            log.debug("seal: %s opens the lips %.2f of the mouth width; best closing shape %s "
                      "(residual %.2f)", name[i], width[at[i]], name[j], r)
            if r < residual and (j not in best or r < best[j].residual):
                best[j] = SealPair(i, j, name[i], name[j], r, float(width[at[i]]))
        pairs = sorted(best.values(), key=lambda p: p.opening)
    seen = set()
    for p in pairs:
        if p.closing in seen:
            raise JobError(f"transfer.seal_pairs: {p.closing_name} closes two shapes",
                           prim=source_name)
        seen.add(p.closing)
    return pairs


def seal_bias(rows, pair: SealPair, shapes, source_offsets: np.ndarray,
              target_offsets: np.ndarray, press: float = 0.0) -> tuple:
    """The closing shape's rows (and its inbetweens') and their contact bias.

    rows : ContactRows with a ``lips`` region (the seal solver's); shapes : (name, weight) per
    row; source_offsets : (c, ns, 3), target_offsets : (c, nt, 3) the skin's ordinary transfer
    (the opening shape's result is read there). Returns (rows (b,) int, bias (b, r, 3)): solve
    those rows with the seal solver and add ``solve_contact_bias(bias)``.
    """
    lips = rows.regions["lips"]
    d = np.asarray(source_offsets)
    opened = rows.target @ np.asarray(target_offsets[pair.opening])  # (r, 3)
    sealed = rows.want((d[pair.opening] + d[pair.closing])[None])[0]  # source's state, mapped
    state = -opened + press * sealed
    which = [k for k, (n, w) in enumerate(shapes) if n == pair.closing_name and w is not None]
    ids = np.array(which, dtype=np.int64)
    want = rows.want(d[ids])  # (b, r, 3)
    bias = np.zeros_like(want)
    wts = np.array([shapes[k][1] for k in which], dtype=np.float64)
    bias[:, lips] = wts[:, None, None] * state[None, lips] - want[:, lips]
    return ids, bias


def seal_checks(source: Margins, target: Margins, pairs, source_offsets, target_offsets,
                to_mm: float, floor: float, press: float = 0.0,
                max_crossing_mm: float = 0.3) -> list:
    """The self-check of every seal pair: one dict per pair for the report.

    ``gap_change_mm`` / ``source_gap_change_mm``: mean change of the lip gap along the height
    at the margin pairs after opening + closing (0 = as at rest; negative = pressed past;
    the source's scaled by the mouth widths); ``crossing_mm``, ``source_crossing_mm`` (scaled):
    deepest upper-below-lower. Warns when the target's lips stay open by more than
    ``max_crossing_mm``, or cross deeper than it beyond ``press`` × the source's crossing.
    """
    out = []
    ratio = target.size / source.size
    for p in pairs:
        ds = np.asarray(source_offsets[p.opening] + source_offsets[p.closing])[None]
        dt = np.asarray(target_offsets[p.opening] + target_offsets[p.closing])[None]
        gs = float((source.relative(ds)[0] @ source.height).mean() * ratio * to_mm)
        gt = float((target.relative(dt)[0] @ target.height).mean() * to_mm)
        _, xs = region_closure(source, ds, floor)
        _, xt = region_closure(target, dt, floor)
        xs_mm, xt_mm = float(xs[0] * ratio * to_mm), float(xt[0] * to_mm)
        label = f"{p.opening_name} + {p.closing_name}"
        warnings = []
        if gt > max_crossing_mm:
            warnings.append(f"lips: {label} leaves them {gt:.2f} mm open")
        if xt_mm > max_crossing_mm + press * xs_mm:
            warnings.append(f"lips: {label} crosses them by {xt_mm:.2f} mm")
        out.append({"opening": p.opening_name, "closing": p.closing_name,
                    "residual": round(p.residual, 4), "opening_width": round(p.opening_width, 4),
                    "press": press, "gap_change_mm": round(gt, 4),
                    "source_gap_change_mm": round(gs, 4), "crossing_mm": round(xt_mm, 4),
                    "source_crossing_mm": round(xs_mm, 4),
                    "status": "warning" if warnings else "ok", "warnings": warnings})
    return out


def apply_seals(source: dict, target: dict, source_offsets: np.ndarray,
                target_offsets: np.ndarray, shapes, tcfg, make_solver,
                source_name: str = "") -> list:
    """Find the seal pairs and re-solve their closing shapes in place; returns the pairs.

    source, target : ``find_margins`` of each skin; source_offsets (c, ns, 3), target_offsets
    (c, nt, 3) the skin's ordinary transfer (closing rows are overwritten); shapes : (name,
    weight) per row; tcfg : TransferConfig; make_solver : callable(ContactRows, offsets (b, ns,
    3)) -> TransferSolver with the static anchors and guides of those shapes.
    """
    from facedt_usd.transfer.contacts import contact_rows

    if "lips" not in source or "lips" not in target or tcfg.contact_weight <= 0:
        return []
    pairs = find_seal_pairs(source["lips"], source_offsets, shapes, tcfg.seal_pairs,
                            tcfg.seal_opening, tcfg.seal_residual, source_name)
    if not pairs:
        return []
    regions = {r.strip() for r in tcfg.contact_regions.split(",") if r.strip()} | {"lips"}
    floors = (tcfg.contact_gap_floor_eyes, tcfg.contact_gap_floor_lips)
    rows = contact_rows(source, target, len(source_offsets[0]), len(target_offsets[0]), floors,
                        tcfg.contact_band_weight, tuple(sorted(regions)), source_offsets)
    work = [seal_bias(rows, p, shapes, source_offsets, target_offsets, tcfg.seal_press)
            for p in pairs]
    ids = np.concatenate([w[0] for w in work])
    bias = np.concatenate([w[1] for w in work])
    # the closing shapes' own static anchors: held where the source is still in them
    solver = make_solver(rows, source_offsets[ids])
    target_offsets[ids] = solver.solve_offsets(source_offsets[ids]) + \
        solver.solve_contact_bias(bias)
    for p in pairs:
        log.info("%s: %s + %s seal the lips (residual %.2f): %s re-solved with the lip rows",
                 source_name, p.opening_name, p.closing_name, p.residual, p.closing_name)
    return pairs
