"""Benchmark of the built-in SDM landmark detector (not collected by pytest).

    python tests/bench/detector.py [--model PATH] [--per-set N] [--resolution 512]
    python tests/bench/detector.py --heldout 40        # only heldout_nme(40)

``heldout_nme(count)`` is importable (``from detector import heldout_nme`` with tests/bench on
``sys.path``) for other benchmarks.

Held-out ICT scenes are draws of ``synth.HELDOUT_STREAM`` (never used in training), rendered at
the pipeline's default resolution. Prints NME (mean point error / outer-eye-corner distance,
iBUG 36-45) per set, failure rate (NME > 10 %), detection time, and the confidence of good sets
versus provoked failures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from facedt_train.synth import HELDOUT_STREAM, ICTModel, make_scene, rotation  # noqa: E402
from facedt_usd.config import LandmarkConfig  # noqa: E402
from facedt_usd.landmarks.sdm import DEFAULT_MODEL, SDMDetector, nme  # noqa: E402
from facedt_usd.raster import render  # noqa: E402


def shared_data() -> Path:
    env = os.environ.get("FACEDT_SHARED_DATA")
    return Path(env) if env else ROOT / ".." / "shared" / "data"


def load_obj(path):
    pts, tris = [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            pts.append([float(v) for v in line.split()[1:4]])
        elif line.startswith("f "):
            ids = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            tris += [[ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1)]
    return np.array(pts), np.array(tris)


def sphere(n=48, noise=0.0, seed=0):
    u, v = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False))
    p = np.stack([np.sin(u) * np.cos(v), np.cos(u), np.sin(u) * np.sin(v)], -1).reshape(-1, 3)
    if noise:
        rng = np.random.default_rng(seed)
        k = rng.normal(size=(6, 3))
        p = p * (1 + noise * np.sin(p @ k.T).sum(axis=1, keepdims=True) / 3)
    iu, iv = np.meshgrid(np.arange(n - 1), np.arange(2 * n))
    a = (iv * n + iu).ravel()
    b = (((iv + 1) % (2 * n)) * n + iu).ravel()
    tris = np.concatenate([np.stack([a, a + 1, b + 1], 1), np.stack([a, b + 1, b], 1)])
    # orient towards +Z camera for the front half
    fn = np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]])
    cen = p[tris].mean(axis=1)
    flip = (fn * cen).sum(axis=1) < 0
    tris[flip] = tris[flip][:, ::-1]
    return p, tris


def run(det, image, valid, truth=None):
    t = time.perf_counter()
    d = det.detect(image, valid)
    ms = (time.perf_counter() - t) * 1e3
    return (nme(d.points, truth) if truth is not None else np.nan), d.confidence, ms


def heldout_nme(count: int = 40, model: str | None = None, resolution: int = 512) -> dict:
    """NME of the shipped (or ``model``) SDM detector on ``count`` held-out frontal ICT faces.

    Scenes are ``make_scene(HELDOUT_STREAM, 20000 + i, kind="default", yaw=0)`` (default render
    style, identities and expressions drawn as in the held-out stream). Prints a one-line markdown
    table and returns ``{"n", "nme_mean", "nme_median", "nme_max", "failures", "ms_mean",
    "nme"}`` (NME as fractions of the outer-eye distance, ``nme`` the per-face list).
    """
    det = SDMDetector.load(model or DEFAULT_MODEL)
    ict = ICTModel(shared_data() / "ict-facekit" / "ict_facekit.npz")
    errs, mss = [], []
    for i in range(count):
        s = make_scene(ict, HELDOUT_STREAM, 20000 + i, resolution=resolution, kind="default",
                       yaw=0.0)
        e, _, ms = run(det, s.image, s.valid, s.truth)
        errs.append(e)
        mss.append(ms)
    e = np.array(errs)
    out = {"n": int(count), "nme_mean": float(e.mean()), "nme_median": float(np.median(e)),
           "nme_max": float(e.max()), "failures": int((e > 0.1).sum()),
           "ms_mean": float(np.mean(mss)), "nme": [float(x) for x in e]}
    print("| held-out frontal ICT | n | NME mean | NME median | NME max | fail >10% | ms mean |\n"
          "|---|---|---|---|---|---|---|\n"
          f"| sdm | {count} | {100 * out['nme_mean']:.2f} % | {100 * out['nme_median']:.2f} % | "
          f"{100 * out['nme_max']:.2f} % | {out['failures']} | {out['ms_mean']:.1f} |")
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=str(DEFAULT_MODEL))
    ap.add_argument("--per-set", type=int, default=8)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--heldout", type=int, default=0,
                    help="only run heldout_nme(N) on N frontal faces")
    ap.add_argument("--stylized-model", default="",
                    help="stylized fallback cascade (default: the shipped one)")
    ap.add_argument("--no-fallback", action="store_true",
                    help="the human cascade alone (landmarks.stylized_fallback false)")
    a = ap.parse_args()
    if a.heldout:
        heldout_nme(a.heldout, a.model, a.resolution)
        return
    data = shared_data()
    det = SDMDetector.load(a.model, LandmarkConfig(stylized_model=a.stylized_model,
                                                   stylized_fallback=not a.no_fallback))
    ict = ICTModel(data / "ict-facekit" / "ict_facekit.npz")
    n, res = a.per_set, a.resolution
    sets = {
        "frontal (default render)": dict(kind="default", yaw=0.0, expressions=False),
        "yaw ±10": dict(kind="default", yaw="10"),
        "yaw ±20": dict(kind="default", yaw="20"),
        "yaw ±30": dict(kind="default", yaw="30"),
        "identity 2σ": dict(kind="default", identity_sigma=2.0),
        "expressions": dict(kind="default", expressions=True),
        "mask-only cut-out": dict(kind="mask"),
        "styled / parts / lowpoly": dict(kind=None),
    }
    rows, good_conf = [], []
    base = 0
    for name, kw in sets.items():
        errs, confs, mss = [], [], []
        for i in range(n):
            kw2 = dict(kw)
            if isinstance(kw2.get("yaw"), str):
                kw2["yaw"] = float(kw2["yaw"]) * (1 if i % 2 else -1)
            if kw2.get("kind") is None:
                kw2["kind"] = ("styled", "parts", "lowpoly")[i % 3]
            s = make_scene(ict, HELDOUT_STREAM, base + i, resolution=res, **kw2)
            e, c, ms = run(det, s.image, s.valid, s.truth)
            errs.append(e)
            confs.append(c)
            mss.append(ms)
        base += 1000
        good_conf += confs
        rows.append((name, errs, confs, mss))
    # MediaPipe canonical face (foreign topology, 468 vertices)
    mp = data / "mediapipe-canonical"
    p, t = load_obj(mp / "canonical_face_model.obj")
    ids = np.array([int(x) for x in (mp / "landmarks68.txt").read_text().split()])
    errs, confs, mss = [], [], []
    for yaw in (0.0, -15.0, 15.0):
        q = p @ rotation(yaw, 0, 0).T
        r = render(q, t, resolution=res)
        e, c, ms = run(det, r.image, r.valid, r.project(q[ids]))
        errs.append(e)
        confs.append(c)
        mss.append(ms)
    good_conf += confs
    rows.append(("MediaPipe canonical (0, ±15 yaw)", errs, confs, mss))

    print(f"\nSDM detector benchmark, model {a.model}, {res}px renders, {n} per ICT set\n")
    print("| set | n | NME mean | NME median | fail >10% | conf min | conf median | ms mean |")
    print("|---|---|---|---|---|---|---|---|")
    allerr = []
    for name, errs, confs, mss in rows:
        e = np.array(errs)
        allerr += errs
        print(f"| {name} | {len(e)} | {100 * e.mean():.2f} % | {100 * np.median(e):.2f} % | "
              f"{100 * (e > 0.1).mean():.0f} % | {min(confs):.3f} | {np.median(confs):.3f} | "
              f"{np.mean(mss):.1f} |")
    e = np.array(allerr)
    print(f"| **all** | {len(e)} | {100 * e.mean():.2f} % | {100 * np.median(e):.2f} % | "
          f"{100 * (e > 0.1).mean():.1f} % | | | |")

    # provoked failures
    bad = {}
    for i in range(max(3, n // 2)):
        s = make_scene(ict, HELDOUT_STREAM, 9000 + i, resolution=res, kind="default")
        bad.setdefault("upside down", []).append(
            run(det, np.ascontiguousarray(s.image[::-1, ::-1]),
                np.ascontiguousarray(s.valid[::-1, ::-1]))[1])
        s = make_scene(ict, HELDOUT_STREAM, 9100 + i, resolution=res, kind="default", yaw=180.0)
        bad.setdefault("back of head", []).append(run(det, s.image, s.valid)[1])
        ps, ts = sphere(noise=0.0)
        r = render(ps, ts, resolution=res, light=[np.sin(i), 0.5, 1.0])
        bad.setdefault("sphere", []).append(run(det, r.image, r.valid)[1])
        ps, ts = sphere(noise=0.6, seed=i)
        r = render(ps, ts, resolution=res)
        bad.setdefault("random blob", []).append(run(det, r.image, r.valid)[1])
    print("\n| input | n | confidence min | median | max |")
    print("|---|---|---|---|---|")
    g = np.array(good_conf)
    print(f"| good faces (all sets above) | {len(g)} | {g.min():.3f} | {np.median(g):.3f} | "
          f"{g.max():.3f} |")
    worst_bad = 0.0
    for k, v in bad.items():
        v = np.array(v)
        worst_bad = max(worst_bad, v.max())
        print(f"| {k} | {len(v)} | {v.min():.3f} | {np.median(v):.3f} | {v.max():.3f} |")
    print(f"\nseparation: min good {g.min():.3f} vs max bad {worst_bad:.3f} "
          f"({'no overlap' if g.min() > worst_bad else 'OVERLAP'})")


if __name__ == "__main__":
    main()
