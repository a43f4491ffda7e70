"""Seed and re-detect (not collected by pytest): stylized warps of held-out heads, refused or
wrong without seeds, found with five seed points.

    python tests/bench/seeded.py [--faces 3] [--model PATH]

Faces: held-out ICT identities and the MakeHuman head (its reference = its own unseeded
detection), warped towards stylized proportions, the warp carrying the ground-truth vertex ids:
``big-eyes`` (the eye regions scaled x1.7 about each eye centre, smooth fall-off), ``cartoon``
(eyes x2.1, the nose x0.4 and flattened to 0.2 of its depth, mouth x1.5 wide, chin pulled up),
and the ``double-back`` head of
tests/bench/refusal_corpus.py (open at the back, double-sided, turned away). Each runs without
seeds and with the five seeds (eye centres as 3D positions, nose tip and mouth corners as vertex
ids of the ground truth). Verdicts as in refusal_corpus.py (found / refused / WRONG).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

from facedt_usd.config import RenderConfig  # noqa: E402
from facedt_usd.errors import LandmarkError  # noqa: E402
from facedt_usd.landmarks.detector import get_detector  # noqa: E402
from facedt_usd.landmarks.locate import locate_landmarks  # noqa: E402
from facedt_usd.landmarks.seeds import Seeds  # noqa: E402
from tests.bench.landmarks3d import ICTSets, shared_data  # noqa: E402
from tests.bench.refusal_corpus import (  # noqa: E402
    add_fallback_args,
    centroids,
    fallback_config,
    judge,
    usd_meshes,
    variant,
)


def seeds_of(points, gt) -> dict:
    """The five seeds of ground-truth ids ``gt`` (68,): eye centres as positions, the rest ids."""
    return {"eye_right": points[gt[36:42]].mean(axis=0).tolist(),
            "eye_left": points[gt[42:48]].mean(axis=0).tolist(),
            "nose_tip": int(gt[30]), "mouth_right": int(gt[48]), "mouth_left": int(gt[54])}


def _scale_about(points, centre, radius, factor):
    """Points within ~``radius`` of ``centre`` (3,) scaled by ``factor`` (3,) about it, with a
    smooth fall-off (weight 1 inside radius/2, 0 beyond radius)."""
    d = np.linalg.norm(points - centre, axis=1)
    w = np.clip((radius - d) / (0.5 * radius), 0.0, 1.0)
    w = w * w * (3 - 2 * w)
    return points + w[:, None] * (points - centre) * (np.asarray(factor, float) - 1.0)


def stylize(points, gt, kind):
    p = np.array(points, dtype=np.float64)
    eye = float(np.linalg.norm(p[gt[36]] - p[gt[45]]))
    for grp in (slice(36, 42), slice(42, 48)):
        c = p[gt[grp]].mean(axis=0)
        f = (1.7, 1.7, 1.2) if kind == "big-eyes" else (2.1, 2.1, 1.3)
        p = _scale_about(p, c, 0.42 * eye, f)
    if kind == "cartoon":
        p = _scale_about(p, p[gt[30]], 0.45 * eye, (0.4, 0.4, 0.2))
        mc = p[gt[48:68]].mean(axis=0)
        p = _scale_about(p, mc, 0.6 * eye, (1.5, 1.0, 1.0))
        chin = p[gt[8]]
        p = _scale_about(p, chin + [0, 0.3 * eye, 0], 0.7 * eye, (1.0, 0.7, 1.0))
    return p


def faces(n):
    ict = ICTSets()
    out = []
    for k in range(n):
        m, canon, gt = ict.face(310_000 + k)
        out.append((f"ict-{k}", m, canon, gt))
    m, canon = usd_meshes(shared_data() / "makehuman-faceunits" / "neutral.usda",
                          name="/makehuman")
    out.append(("makehuman", m, canon, None))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--faces", type=int, default=3)
    ap.add_argument("--model", default=None, help="SDM model file (default: the shipped one)")
    add_fallback_args(ap)
    a = ap.parse_args(argv)
    lcfg, rcfg = fallback_config(a), RenderConfig()
    det = get_detector("sdm", a.model or "", lcfg)
    rows = []
    for name, m, canon, gt in faces(a.faces):
        if gt is None:
            gt = locate_landmarks(m, canon, det, lcfg, rcfg).vertex_ids
        for kind in ("big-eyes", "cartoon", "double-back"):
            if kind == "double-back":
                cm, cp, _, _ = variant(m, canon, kind)
                ref = centroids(canon, gt)
            else:
                cp = stylize(canon, gt, kind)
                cm = m.with_points(cp)
                ref = centroids(cp, gt)
            for seeded in (False, True):
                seeds = Seeds.parse(seeds_of(cp, gt), cp, cm.name) if seeded else None
                t0 = time.perf_counter()
                try:
                    res = locate_landmarks(cm, cp, det, lcfg, rcfg, seeds=seeds)
                    frame = canon if kind == "double-back" else cp
                    verdict, err = judge(ref, centroids(frame, res.vertex_ids), False)
                    conf = res.confidence
                    extra = "fallback" if res.detector_figures.get("seed_fallback") else ""
                except LandmarkError:
                    verdict, err, conf, extra = "refused", float("nan"), float("nan"), ""
                secs = time.perf_counter() - t0
                rows.append((name, kind, "5 seeds" if seeded else "none", verdict, err, conf,
                             extra, secs))
                print(f"{name:10s} {kind:12s} {rows[-1][2]:8s} {verdict:30s} {err:.3f} "
                      f"conf {conf:.2f} {extra} {secs:.1f} s", flush=True)
    print()
    print("| face | variant | seeds | verdict | eye/mouth error (eye dist.) | confidence | s |")
    print("|---|---|---|---|---|---|---|")
    for name, kind, sd, verdict, err, conf, extra, secs in rows:
        e = "–" if not np.isfinite(err) else f"{err:.3f}"
        c = "–" if not np.isfinite(conf) else f"{conf:.2f}"
        v = verdict + (f" ({extra})" if extra else "")
        print(f"| {name} | {kind} | {sd} | {v} | {e} | {c} | {secs:.1f} |")
    seeded = [r for r in rows if r[2] == "5 seeds"]
    wrong = [r for r in rows if r[3].startswith("WRONG")]
    print(f"\nwith 5 seeds: {sum(r[3] == 'found' for r in seeded)} of {len(seeded)} found; "
          f"without: {sum(r[3] == 'found' for r in rows if r[2] == 'none')} of "
          f"{len(rows) - len(seeded)}; WRONG: {len(wrong)}")
    return 1 if wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
