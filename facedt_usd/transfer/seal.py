"""Lips that seal: the shape pairs a source sums to close its mouth, and their target rows.

A source's ``jawOpen + mouthClose`` means "jaw open, lips sealed", but what "sealed" looks like
is the rig's own choice: ICT's sum does not bring its inner lip line back to rest, it presses it
6-10 mm past itself along the height (the upper lip rolls in front of the lower one); the
MakeHuman rig's sum returns its lip margins to their rest configuration (within 0.1-0.4 mm).
Carried over as it is (the gradients, or the contact rows of
:mod:`facedt_usd.transfer.contacts` mapping the source's relative lip motion) ICT's pressing-past
leaves MakeHuman's lips 8 mm apart at its rig's lip pairs, crossed. This module fixes the sum,
not each shape's look:

**Seal pairs** (found from the data, not from names). At the source's lip margin pairs
(:class:`~facedt_usd.transfer.contacts.Margins`), ``r_s`` (k, 3) is a shape's relative motion
(upper minus lower point). An *opening* shape ``i`` opens the lips by more than
``TransferConfig.seal_opening`` × the mouth width along the height (mean over the pairs; ICT's
jawOpen: 0.51-0.53); its *closing* shape ``j`` is the full shape, itself no opening one, that
best cancels it, ``ρ = ‖r_i + r_j‖ / ‖r_i‖`` smallest (ICT's mouthClose: 0.29), accepted when
``ρ < TransferConfig.seal_residual`` (0.5); a closing shape seals one opening (the best).
``TransferConfig.seal_pairs``: ``"auto"`` (the rule above), ``""`` (off) or explicit
``"jawOpen+mouthClose,..."`` names.

**Seal rows** (``TransferConfig.seal_mode = "closed"`` or ``"rest"``). Every shape but the
closing ones keeps the ordinary transfer (the lip rows stay off there: on MakeHuman they cost
the median cosine to its rig 0.764 → 0.711). The closing shapes are solved once more, with the
lip rows on (a second factorization with the static anchors of the closing shapes alone, the lip
rows weighted ``TransferConfig.seal_weight``) and the rows' wanted relative motion set to

    C u_j = - C u_i

with ``C`` the target's lip row operator (margin pairs, and the lip band up to
``TransferConfig.seal_band`` × the width beyond the margins, relative to the facing margin)
and ``u_i`` the transferred opening shape: ``u_i + u_j`` holds the target's lips in their rest
configuration against each other (``"rest"``). ``"closed"`` (the default) also closes what the
target's lips stand open at rest beyond the source's closed lips:

    C u_j = - C u_i + C g

with ``g = -λ u_i`` (:func:`closing_field`) a part of the transferred opening shape taken back
on the lips (their margins and bands): at each width fraction the part that closes the margin
pair's gap along the height from its rest gap ``γ_t`` (as far as the camera sees it open,
:func:`~facedt_usd.transfer.contacts.seen_open`: lips that touch in front of a mouth hole cut
behind them are closed lips, ``TransferConfig.seal_cover``) to the source's closed gap
(:func:`closed_scale`: the median of the source's rest gaps ``γ_s``, × the ratio of the mouth
widths, at least ``seal_closed_floor`` × the width), times a share ramping from 0 to 1 as the
target's median rest gap goes from ``seal_open_from`` (2) to ``seal_open_full`` (3) × that
(:func:`open_share`; lips that touch at rest read 1.1-1.8 × by how their loop is sampled and are
held as at rest, to the bit). A neutral modelled with the lips apart (a relaxed jaw, as scans
and many rigs are: MakeHuman with 0.15 of its jawOpen at rest, 5.9 mm apart at its rig's pairs)
then seals in the sum: −0.01 mm from its rig's sealed gap, 4.08 over it in ``"rest"`` (the lip
margins measure their height in the image plane, ``contacts._axes``). Below the band the chin
stays where the gradients put it (the jaw stays open: with the eyes' 0.5 band the chin was
pulled back up, 17 mm off on ICT). An inbetween of the closing shape at weight ``w`` gets ``w``
× that. Each shape stays one fixed shape (sums with every other shape are linear); point-cache
frames keep the ordinary transfer.
``seal_mode = "source"`` keeps the ordinary transfer (the target keeps the source's sealed
state: right for a target of the source's rig family, which no geometry here tells apart).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from facedt_usd.errors import JobError
from facedt_usd.transfer.contacts import ContactRows, Margins, contact_rows

__all__ = ["SealPair", "find_seal_pairs", "seal_bias", "seal_checks", "closed_scale",
           "contact_gap", "open_share", "closing_excess", "closing_field"]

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
    names = sorted(full)
    shown = ", ".join(names[:12]) + (f" and {len(names) - 12} more" if len(names) > 12 else "")
    raise JobError(f"transfer.seal_pairs names the shape {name!r}, which the source has not "
                   f"(its shapes: {shown}); fix the names or set transfer.seal_pairs = auto",
                   prim=source)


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


def closed_scale(source: Margins, target: Margins, floor: float = 0.01) -> float:
    """The gap along the height at which the target's lips count as closed: the source's rest
    gap at its margin pairs (the median, >= 0: one pair of a coarse loop may sit a segment off)
    scaled by the ratio of the mouth widths, and at least ``floor`` × the target's mouth width
    (``TransferConfig.seal_closed_floor``): lips that touch at rest read 0.009-0.011 of the
    width apart on ICT's and MakeHuman's loops, the demo's source lips cross a little (the
    median -0.002), and a closed gap of 0 made any target's lips read as apart."""
    sigma = target.size / source.size
    src = sigma * float(np.median(np.maximum(source.seen_gap, 0.0)))
    return max(src, float(floor) * target.size)


def contact_gap(source: Margins, target: Margins, floor: float = 0.01) -> np.ndarray:
    """(k,) the gap along the height the target's margin pairs close to in a seal:
    :func:`closed_scale`, or the target's own rest gap where that is smaller (lips that touch
    at rest, the corners)."""
    return np.minimum(np.maximum(target.seen_gap, 0.0), closed_scale(source, target, floor))


def open_share(source: Margins, target: Margins, ramp=(2.0, 3.0), floor: float = 0.01) -> float:
    """How much of their excess gap the target's lips close in a seal, in [0, 1]: 0 while their
    median rest gap is below ``ramp[0]`` × :func:`closed_scale`, 1 from ``ramp[1]`` ×, linear
    between. Lips that touch at rest differ from the source's closed gap by how their loop is
    sampled (MakeHuman 1.1 ×, a 1,200-vertex mask 1.4 ×, the stylized ICT heads 1.4-1.8 ×);
    closing that difference pressed the mask's coarse lips 0.8 mm past each other. MakeHuman
    with 0.08 of its jawOpen at rest stands 5 × apart, with 0.15 7 ×."""
    closed = closed_scale(source, target, floor)
    if not closed > 0:
        return 0.0
    r = float(np.median(np.maximum(target.seen_gap, 0.0))) / closed
    lo, hi = float(ramp[0]), float(ramp[1])
    return float(np.clip((r - lo) / max(hi - lo, 1e-12), 0.0, 1.0))


def closing_excess(source: Margins, target: Margins, ramp=(2.0, 3.0),
                   floor: float = 0.01) -> np.ndarray:
    """(k,) how far ``closed`` closes each of the target's margin pairs along the height: the
    part of its rest gap beyond :func:`contact_gap`, × :func:`open_share` (0 for lips that touch
    at rest). The pair's closed gap is its rest gap (>= 0) minus this."""
    share = open_share(source, target, ramp, floor)
    if not share > 0:
        return np.zeros(len(target.tau))
    return share * (np.maximum(target.seen_gap, 0.0) - contact_gap(source, target, floor))


def closing_field(target: Margins, opening: np.ndarray, excess: np.ndarray) -> np.ndarray:
    """(n, 3) a motion of the target's skin that closes its margin pairs by ``excess`` (k,)
    (:func:`closing_excess`), the way the opening shape opens them: ``-λ(τ)`` × the
    transferred opening shape ``opening`` (n, 3) on the lips' margin points and band vertices
    (0 elsewhere), ``λ`` the excess over the opening's own relative motion along the height at
    each width fraction (in [0, 1]). A neutral with the lips apart is taken as the closed lips
    partly opened: a relaxed jaw has dropped the lower lip down *and back*, and closing along
    the height alone left MakeHuman's lower lip 3.4 mm behind the upper one at its rig's pairs
    (its rig: 0.8 mm)."""
    o = np.asarray(opening, dtype=np.float64)
    n = len(o)
    if not (np.asarray(excess) > 0).any():
        return np.zeros((n, 3))
    opens = target.relative(o[None])[0] @ target.height  # (k,) the opening's own opening
    tiny = 1e-3 * target.size
    lam = np.clip(np.where(opens > tiny, excess / np.maximum(opens, tiny), 0.0), 0.0, 1.0)
    # the pairs' segment ends: each the weighted mean λ of the pairs on it; band vertices at
    # their width fraction
    num, den = np.zeros(n), np.zeros(n)
    for ids, w in ((target.upper, target.upper_w), (target.lower, target.lower_w)):
        num += np.bincount(ids.ravel(), weights=(w * lam[:, None]).ravel(), minlength=n)
        den += np.bincount(ids.ravel(), weights=w.ravel(), minlength=n)
    scale = np.zeros(n)
    at = den > 0
    scale[at] = num[at] / den[at]
    for side in ("upper", "lower"):
        if target.band and side in target.band:
            bid, btau = target.band[side][0], target.band[side][1]
            scale[bid] = np.interp(btau, target.tau, lam)
    return -scale[:, None] * o


def seal_bias(rows, pair: SealPair, shapes, source_offsets: np.ndarray,
              target_offsets: np.ndarray, closing: np.ndarray | None = None) -> tuple:
    """The closing shape's rows (and its inbetweens') and their contact bias.

    rows : ContactRows with a ``lips`` region (the seal solver's); shapes : (name, weight) per
    row; source_offsets : (c, ns, 3), target_offsets : (c, nt, 3) the skin's ordinary transfer
    (the opening shape's result is read there); closing : (nt, 3) :func:`closing_field`, or
    None (``seal_mode = "rest"``). Returns (rows (b,) int, bias (b, r, 3)): solve those rows
    with the seal solver and add ``solve_contact_bias(bias)``.
    """
    lips = rows.regions["lips"]
    d = np.asarray(source_offsets)
    state = -(rows.target @ np.asarray(target_offsets[pair.opening]))  # (r, 3): back to rest
    if closing is not None:  # and on, to the closed lips
        state = state + rows.target @ closing
    which = [k for k, (n, w) in enumerate(shapes) if n == pair.closing_name and w is not None]
    ids = np.array(which, dtype=np.int64)
    want = rows.want(d[ids])  # (b, r, 3)
    bias = np.zeros_like(want)
    wts = np.array([shapes[k][1] for k in which], dtype=np.float64)
    bias[:, lips] = wts[:, None, None] * state[None, lips] - want[:, lips]
    return ids, bias


def _crossing(m: Margins, offsets: np.ndarray) -> float:
    """Deepest upper-below-lower of offsets (1, n, 3) beyond the pair's own at rest (lips that
    touch at rest may cross a little there already)."""
    now = m.rest_gap + m.relative(offsets)[0] @ m.height
    return float(np.max(np.maximum(-now, 0.0) - np.maximum(-m.rest_gap, 0.0), initial=0.0))


def seal_checks(source: Margins, target: Margins, pairs, source_offsets, target_offsets,
                to_mm: float, max_crossing_mm: float = 0.3,
                mode: str = "closed", ramp=(2.0, 3.0), floor: float = 0.01) -> list:
    """The self-check of every seal pair: one dict per pair for the report.

    ``mode``: ``closed`` (the closing shape was re-solved: the sum closes the target's lips to
    :func:`contact_gap`), ``rest`` (re-solved: the sum holds them as at rest) or ``source`` (the
    ordinary transfer: the target keeps the source's sealed state);
    ``gap_change_mm`` / ``source_gap_change_mm``:
    mean change of the lip gap along the height at the margin pairs after opening + closing
    (0 = as at rest; negative = pressed past; the source's scaled by the mouth widths);
    ``gap_mm``: the mean gap left along the height (the rest gap plus that change; negative =
    crossed), ``closed_gap_mm`` the mean gap ``closed`` closes to (the rest gap less
    :func:`closing_excess` of ``ramp`` and ``floor``, the ``seal_open_*`` and
    ``seal_closed_floor`` settings), ``rest_gap_mm`` the mean rest gap; ``crossing_mm``,
    ``source_crossing_mm`` (scaled): deepest upper-below-lower beyond the pair's own crossing
    at rest. Warns when the target's lips stay open by more than
    ``max_crossing_mm`` beyond what the mode asks (``closed``: the contact gap; ``rest``: the
    rest gap), or cross deeper than it (beyond the source's own crossing in ``source`` mode).
    """
    out = []
    ratio = target.size / source.size
    closed = np.maximum(target.seen_gap, 0.0) - closing_excess(source, target, ramp, floor)
    for p in pairs:
        ds = np.asarray(source_offsets[p.opening] + source_offsets[p.closing])[None]
        dt = np.asarray(target_offsets[p.opening] + target_offsets[p.closing])[None]
        gs = float((source.relative(ds)[0] @ source.height).mean() * ratio * to_mm)
        change = target.relative(dt)[0] @ target.height
        gt = float(change.mean() * to_mm)
        left = float((target.seen_gap + change).mean() * to_mm)
        closed_mm = float(closed.mean() * to_mm)
        xs_mm = _crossing(source, ds) * ratio * to_mm
        xt_mm = _crossing(target, dt) * to_mm
        label = f"{p.opening_name} + {p.closing_name}"
        warnings = []
        if mode == "closed" and left - closed_mm > max_crossing_mm:
            warnings.append(f"lips: {label} leaves them {left:.2f} mm open (closed lips: "
                            f"{closed_mm:.2f} mm)")
        elif mode != "closed" and gt > max_crossing_mm:
            warnings.append(f"lips: {label} leaves them {gt:.2f} mm more open than at rest")
        allowed = max_crossing_mm + (xs_mm if mode == "source" else 0.0)
        if xt_mm > allowed:
            warnings.append(f"lips: {label} crosses them by {xt_mm:.2f} mm")
        entry = {"opening": p.opening_name, "closing": p.closing_name,
                 "residual": round(p.residual, 4), "opening_width": round(p.opening_width, 4),
                 "mode": mode, "gap_change_mm": round(gt, 4),
                 "source_gap_change_mm": round(gs, 4), "gap_mm": round(left, 4),
                 "closed_gap_mm": round(closed_mm, 4),
                 "rest_gap_mm": round(float(target.seen_gap.mean() * to_mm), 4),
                 "crossing_mm": round(xt_mm, 4),
                 "source_crossing_mm": round(xs_mm, 4)}
        entry.update({"status": "warning" if warnings else "ok", "warnings": warnings})
        out.append(entry)
    return out


def _narrow_band(m: Margins, extent: float) -> Margins:
    """The margins with their bands cut to ``extent`` × the width beyond the margin."""
    if not m.band:
        return m
    band = {side: tuple(x[eta <= extent] for x in (ids, tau, eta, zeta))
            for side, (ids, tau, eta, zeta) in m.band.items()}
    return dataclasses.replace(m, band=band)


def _weighted(rows: ContactRows, region: str, factor: float) -> ContactRows:
    """The rows with one region's weight multiplied by ``factor`` (its rows by its root)."""
    scale = np.ones(len(rows))
    scale[rows.regions[region]] = np.sqrt(factor)
    d = sp.diags(scale)
    return ContactRows((d @ rows.target).tocsr(), (d @ rows.source).tocsr(), rows.maps,
                       rows.regions)


def apply_seals(source: dict, target: dict, source_offsets: np.ndarray,
                target_offsets: np.ndarray, shapes, tcfg, make_solver,
                source_name: str = "") -> list:
    """Find the seal pairs and re-solve the closing shapes that need it, in place.

    source, target : ``find_margins`` of each skin; source_offsets (c, ns, 3), target_offsets
    (c, nt, 3) the skin's ordinary transfer (closing rows are overwritten); shapes : (name,
    weight) per row; tcfg : TransferConfig; make_solver : callable(ContactRows, offsets (b, ns,
    3)) -> TransferSolver with the static anchors and guides of those shapes. Returns the
    pairs.
    """
    if "lips" not in source or "lips" not in target or tcfg.contact_weight <= 0:
        if tcfg.seal_pairs.strip():
            log.info("%s: no seal (the lip loop was not found on both faces, or the contact "
                     "rows are off)", source_name)
        return []
    pairs = find_seal_pairs(source["lips"], source_offsets, shapes, tcfg.seal_pairs,
                            tcfg.seal_opening, tcfg.seal_residual, source_name)
    for p in pairs:
        log.info("%s: %s + %s seal the lips (residual %.2f): %s", source_name, p.opening_name,
                 p.closing_name, p.residual, "the source's sealed state kept (seal_mode = "
                 "source)" if tcfg.seal_mode == "source" else
                 f"{p.closing_name} re-solved to hold the lips as at rest" if
                 tcfg.seal_mode == "rest" else f"{p.closing_name} re-solved to close the lips")
    if not pairs or tcfg.seal_mode == "source":
        return pairs
    regions = {r.strip() for r in tcfg.contact_regions.split(",") if r.strip()} | {"lips"}
    floors = (tcfg.contact_gap_floor_eyes, tcfg.contact_gap_floor_lips)
    # the lips beyond the margins, not the chin: the jaw stays open in a seal
    src = {**source, "lips": _narrow_band(source["lips"], tcfg.seal_band)}
    tgt = {**target, "lips": _narrow_band(target["lips"], tcfg.seal_band)}
    rows = _weighted(contact_rows(src, tgt, len(source_offsets[0]), len(target_offsets[0]),
                                  floors, tcfg.contact_band_weight, tuple(sorted(regions)),
                                  source_offsets, tcfg.contact_absolute,
                                  (tcfg.contact_absolute_from, tcfg.contact_absolute_full)),
                     "lips",
                     tcfg.seal_weight / tcfg.contact_weight)
    excess = None
    if tcfg.seal_mode == "closed":
        t_l = tgt["lips"]
        excess = closing_excess(src["lips"], t_l, (tcfg.seal_open_from, tcfg.seal_open_full),
                                tcfg.seal_closed_floor)
        log.info("%s: the target's lips stand %.3f of the mouth width apart at rest; the seal "
                 "closes them by %.3f", source_name, float(np.median(t_l.seen_gap)) / t_l.size,
                 float(np.median(excess)) / t_l.size)
    work = [seal_bias(rows, p, shapes, source_offsets, target_offsets,
                      None if excess is None else
                      closing_field(tgt["lips"], target_offsets[p.opening], excess))
            for p in pairs]
    ids = np.concatenate([w[0] for w in work])
    bias = np.concatenate([w[1] for w in work])
    # the closing shapes' own static anchors: held where the source is still in them
    solver = make_solver(rows, source_offsets[ids])
    target_offsets[ids] = solver.solve_offsets(source_offsets[ids]) + \
        solver.solve_contact_bias(bias)
    return pairs
