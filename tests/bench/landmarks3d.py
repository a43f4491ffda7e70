"""3D accuracy of the whole landmark step (not collected by pytest).

    python tests/bench/landmarks3d.py [--per-set 20] [--oracle 5] [--resolution 512] [--model PATH]

Every face goes through the product path: ``FaceMesh`` -> ``canonical_frame`` -> (pose: the
canonical points rotated by a yaw about +Y) -> ``locate_landmarks`` with the real detector
(render, detection with its checks, ring search, inverse Z-buffer, eye/mouth correction, view
search when the score is low). Measured per face:

* 2D NME: mean distance of the detector's 68 points to the ground-truth vertices projected on the
  render of the view kept, over the outer-eye-corner distance (iBUG 36-45);
* 3D error: distance between the located vertex and the ground-truth landmark vertex, in mm
  (ICT, the Blender export and MediaPipe are in centimetres), per iBUG group;
* failure: ``LandmarkError`` (refused) or NME > 10 %;
* confidence of the view kept; time of the +Z detect call ("detection with its checks") and of
  the whole ``locate_landmarks`` call.

Sets. Held-out ICT heads: identity weights w ~ N(0, sigma^2) over the 100 modes drawn with
``np.random.default_rng([synth.HELDOUT_STREAM, 100_000 + 1000 * set + i])``; the training draws
only from ``synth.TRAIN_STREAM`` (and the 2D bench tests/bench/detector.py uses held-out indices
< 10_000), so these identities were never seen. The full 17-piece head (shells opaque, as the
pipeline renders a USD of it) frontal, at +-10/20/30 deg yaw (sign alternates), at 2 sigma, with
expressions (jawOpen 0.1-0.8 plus 1-3 random other shapes at 0.2-1.0), and the Face component
alone (a mask: no head, neck, eyeballs or mouth interior), also quadric-decimated to ~1,200
vertices, frontal and at +-20 deg (another studio's coarse face rig; ground truth: the
decimated vertex nearest each ICT landmark). The MediaPipe canonical face (468
vertices, pseudo ground truth ``landmarks68.txt``) and the Blender export of the ICT neutral (read
with pxr, world transform and Z up applied by ``canonical_frame``; ground truth = ICT
``landmarks68``), frontal and at +-10/20 deg yaw.

"Oracle" rows feed the ground-truth pixels (exact projection of the ground-truth vertices) through
the same path instead of the detector: the 3D error that remains is the lift/correction and the
mesh's own landmark definition, not the detector.

Provoked failures: ICT heads upside down and seen from the back (-Z), spheres/ellipsoids, random
blobs and hand-sized lumpy meshes. Their confidence (the +Z render, and the best over every view
``locate_landmarks`` tried) against the lowest good-face confidence.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

import ictdata  # noqa: E402

from facedt_train.synth import HELDOUT_STREAM  # noqa: E402
from facedt_usd.config import LandmarkConfig, RenderConfig  # noqa: E402
from facedt_usd.errors import LandmarkError  # noqa: E402
from facedt_usd.frame import canonical_frame  # noqa: E402
from facedt_usd.landmarks.detector import Detection, get_detector  # noqa: E402
from facedt_usd.landmarks.ibug import (  # noqa: E402
    BROWS,
    EYE_LEFT,
    EYE_RIGHT,
    JAW,
    MOUTH_INNER,
    MOUTH_OUTER,
    NOSE,
    select,
)
from facedt_usd.landmarks.locate import locate_landmarks  # noqa: E402
from facedt_usd.mesh import FaceMesh  # noqa: E402

GROUPS = {
    "jaw": JAW, "brows": BROWS, "nose": NOSE,
    "eyes": np.concatenate([EYE_RIGHT, EYE_LEFT]),
    "mouth": np.concatenate([MOUTH_OUTER, MOUTH_INNER]),
    "inner46": select("inner"),
}
FAIL_NME = 0.10
CM_TO_MM = 10.0


# ----------------------------------------------------------------------------- geometry helpers


def yaw_matrix(deg: float) -> np.ndarray:
    """(3, 3) row-vector rotation about +Y: ``p @ R`` turns the face by ``deg`` (left = +)."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]).T


def roll_matrix(deg: float) -> np.ndarray:
    """(3, 3) row-vector rotation about +Z."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T


def load_obj(path):
    """OBJ -> points (n, 3) float64, polygon counts (f,), indices (sum,) (0-based)."""
    pts, counts, idx = [], [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            pts.append([float(v) for v in line.split()[1:4]])
        elif line.startswith("f "):
            f = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            counts.append(len(f))
            idx += f
    return np.array(pts), np.array(counts), np.array(idx)


def sphere_mesh(n=40, radii=(1.0, 1.0, 1.0), lumps=0.0, seed=0, octaves=6):
    """Closed UV sphere (points (m, 3), triangles (t, 3) outward), optionally lumpy."""
    u, v = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False))
    p = np.stack([np.sin(u) * np.cos(v), np.cos(u), np.sin(u) * np.sin(v)], -1).reshape(-1, 3)
    if lumps:
        rng = np.random.default_rng(seed)
        k = rng.normal(size=(octaves, 3)) * rng.uniform(1.0, 3.0, (octaves, 1))
        ph = rng.uniform(0, 2 * np.pi, octaves)
        p = p * (1 + lumps * np.sin(p @ k.T + ph).sum(axis=1, keepdims=True) / octaves)
    p = p * np.asarray(radii, float)
    iu, iv = np.meshgrid(np.arange(n - 1), np.arange(2 * n))
    a = (iv * n + iu).ravel()
    b = (((iv + 1) % (2 * n)) * n + iu).ravel()
    tris = np.concatenate([np.stack([a, a + 1, b + 1], 1), np.stack([a, b + 1, b], 1)])
    fn = np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]])
    flip = (fn * p[tris].mean(axis=1)).sum(axis=1) < 0
    tris[flip] = tris[flip][:, ::-1]
    area = np.linalg.norm(fn, axis=1)
    return p, tris[area > 1e-12]


def shared_data() -> Path:
    return ictdata.shared_data()


# ----------------------------------------------------------------------------- detectors


class RecordingDetector:
    """Wraps a detector; records (ms, confidence) of every ``detect`` call."""

    def __init__(self, inner):
        self.inner = inner
        self.name = getattr(inner, "name", "wrapped")
        self.calls = []

    def detect(self, image, valid):
        t = time.perf_counter()
        try:
            d = self.inner.detect(image, valid)
        except LandmarkError:
            self.calls.append(((time.perf_counter() - t) * 1e3, 0.0))
            raise
        self.calls.append(((time.perf_counter() - t) * 1e3, float(d.confidence)))
        return d


class OracleDetector:
    """Returns the exact projection of the ground-truth vertices on the +Z render.

    The window is :func:`raster.render`'s documented default framing (bounding box of the points
    used by the triangles, made square, plus the margin).
    """

    name = "oracle"

    def __init__(self, view_points, triangles, gt_ids, resolution, margin):
        used = view_points[np.unique(triangles)]
        lo, hi = used[:, :2].min(0), used[:, :2].max(0)
        side = float(max(hi - lo)) * (1.0 + 2.0 * margin)
        scale = resolution / side
        c = 0.5 * (lo + hi)
        q = view_points[gt_ids]
        self.points = np.stack([q[:, 0] * scale - 0.5 + resolution / 2 - c[0] * scale,
                                -q[:, 1] * scale - 0.5 + resolution / 2 + c[1] * scale], 1)

    def detect(self, image, valid):
        return Detection(points=self.points.copy(), confidence=1.0, details={})


# ----------------------------------------------------------------------------- one face


def nme(pred, truth):
    d = np.linalg.norm(truth[36] - truth[45])
    return float(np.linalg.norm(pred - truth, axis=1).mean() / max(d, 1e-9))


def measure(mesh_local, canon, gt_ids, detector, lcfg, rcfg, oracle=False, triangle_mask=None):
    """Run locate on one posed face.

    mesh_local : FaceMesh in its own units (cm), canon : (n, 3) posed canonical points,
    gt_ids : (68,) ground-truth vertex ids, triangle_mask : (t,) bool triangles drawn (default
    all). Returns a dict.
    """
    mesh = mesh_local.with_points(canon)
    if oracle:
        drawn = mesh.triangles if triangle_mask is None else mesh.triangles[triangle_mask]
        det = OracleDetector(canon, drawn, gt_ids, rcfg.resolution, rcfg.margin)
    else:
        det = RecordingDetector(detector)
    t = time.perf_counter()
    try:
        lm = locate_landmarks(mesh, canon, det, lcfg, rcfg, triangle_mask=triangle_mask)
    except LandmarkError as exc:
        ms = (time.perf_counter() - t) * 1e3
        calls = [] if oracle else det.calls
        return {"refused": True, "error": str(exc), "ms_locate": ms,
                "ms_detect": calls[0][0] if calls else np.nan,
                "conf": max((c for _, c in calls), default=0.0),
                "conf_z": calls[0][1] if calls else 0.0, "views": len(calls),
                "nme": np.nan, "err": np.full(68, np.nan), "e2d": np.full(68, np.nan),
                "off_piece": np.zeros(68, bool),
                "view": "refused"}
    ms = (time.perf_counter() - t) * 1e3
    rot = np.asarray(lm.view_rotation, dtype=np.float64)
    truth2d = lm.raster.project((canon @ rot)[gt_ids])
    ids = lm.vertex_ids
    err = np.full(68, np.nan)
    ok = ids >= 0
    p = mesh_local.points
    err[ok] = np.linalg.norm(p[ids[ok]] - p[gt_ids[ok]], axis=1) * CM_TO_MM
    calls = [] if oracle else det.calls
    comp = mesh_local.components
    off_piece = np.zeros(68, bool)
    off_piece[ok] = comp[ids[ok]] != comp[gt_ids[ok]]
    iod = max(float(np.linalg.norm(truth2d[36] - truth2d[45])), 1e-9)
    e2d = np.linalg.norm(lm.detected - truth2d, axis=1) / iod
    return {"refused": False, "nme": nme(lm.detected, truth2d), "err": err, "e2d": e2d,
            "off_piece": off_piece,
            "conf": float(lm.confidence), "conf_z": calls[0][1] if calls else 1.0,
            "ms_detect": calls[0][0] if calls else np.nan, "ms_locate": ms,
            "views": len(calls), "view": lm.view}


# ----------------------------------------------------------------------------- the sets


class ICTSets:
    """Held-out ICT heads (full head or Face-only mask)."""

    def __init__(self):
        self.ict = ictdata.load_ict()
        ict = self.ict
        self.names = [str(x) for x in ict["expression_names"]]
        self.lm = ict["landmarks68"].astype(np.int64)
        self.full = FaceMesh(ict["neutral"], ict["face_vertex_counts"],
                             ict["face_vertex_indices"], name="/ICT/Head")
        keep = ictdata.vertex_mask(ict, ("Face",))
        ids, counts, idx = ictdata.polygons_subset(ict, keep)
        self.mask_ids = ids
        self.mask = FaceMesh(ict["neutral"][ids], counts, idx, name="/ICT/FaceMask")
        pos = np.searchsorted(ids, self.lm)
        if not (ids[np.minimum(pos, len(ids) - 1)] == self.lm).all():
            raise RuntimeError("an ICT landmark is outside the Face component")
        self.mask_lm = pos.astype(np.int64)
        lab = ictdata.component_labels(ict)
        names = [str(x) for x in ict["component_names"]]
        shells = [names.index(x) for x in names
                  if x.startswith(("LacrimalFluid", "EyeBlend", "EyeOcclusion"))]
        #: (t,) bool: the full head without the transparent shells
        self.no_shells = ~np.isin(lab[self.full.triangles[:, 0]], shells)

    def head(self, seed_index, sigma=1.0, expression=False):
        rng = np.random.default_rng([HELDOUT_STREAM, seed_index])
        w = rng.normal(0.0, sigma, self.ict["identity_modes"].shape[0])
        pts = ictdata.identity(self.ict, w)
        if expression:
            e = np.zeros(len(self.names))
            jaw = self.names.index("jawOpen")
            others = [k for k in range(len(e)) if k != jaw]
            k = int(rng.integers(1, 4))
            pick = rng.choice(others, size=k, replace=False)
            e[pick] = rng.uniform(0.2, 1.0, k)
            e[jaw] = rng.uniform(0.1, 0.8)
            pts = pts + np.tensordot(e, self.ict["expression_modes"], axes=1)
        return pts

    def face(self, seed_index, sigma=1.0, expression=False, mask=False, yaw=0.0, lowpoly=0):
        """-> (local FaceMesh in cm, posed canonical points, gt ids). ``lowpoly``: the mask
        quadric-decimated to about that many vertices (another studio's coarse face rig), its
        ground truth the decimated vertex nearest each ICT landmark (a pseudo ground truth, as
        MediaPipe's)."""
        pts = self.head(seed_index, sigma, expression)
        if mask:
            m, gt = self.mask.with_points(pts[self.mask_ids]), self.mask_lm
        else:
            m, gt = self.full.with_points(pts), self.lm
        if lowpoly:
            from scipy.spatial import cKDTree

            p, t = ictdata.decimate(m.points, m.triangles, lowpoly)
            gt = cKDTree(p).query(m.points[gt])[1].astype(np.int64)
            m = FaceMesh.from_triangles(p, t, name="/ICT/LowPolyMask")
        fr = canonical_frame(m.points, mask=m.used_vertices, name=m.name)
        return m, fr.to_canonical(m.points) @ yaw_matrix(yaw), gt


def mediapipe_face():
    d = shared_data() / "mediapipe-canonical"
    p, counts, idx = load_obj(d / "canonical_face_model.obj")
    gt = np.array([int(x) for x in (d / "landmarks68.txt").read_text().split()], np.int64)
    m = FaceMesh(p, counts, idx, name="/MediaPipe/canonical_face_model")
    fr = canonical_frame(p, mask=m.used_vertices, name=m.name)
    return m, fr.to_canonical(p), gt


def blender_face(ict_landmarks):
    from pxr import Usd, UsdGeom

    path = shared_data() / "blender-export" / "ict_head_57_shapekeys.usdc"
    stage = Usd.Stage.Open(str(path))
    prim = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    mesh = UsdGeom.Mesh(prim)
    pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64)
    l2w = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(
        Usd.TimeCode.Default()), dtype=np.float64)
    up = str(UsdGeom.GetStageUpAxis(stage))
    m = FaceMesh(pts, counts, idx, name=str(prim.GetPath()))
    fr = canonical_frame(pts, l2w, up, mask=m.used_vertices, name=m.name)
    return m, fr.to_canonical(pts), ict_landmarks


# ----------------------------------------------------------------------------- tables


def fmt(x, digits=2, pct=False):
    if x is None or not np.isfinite(x):
        return "–"
    return f"{100 * x:.{digits}f} %" if pct else f"{x:.{digits}f}"


def _nan(fn, x):
    x = np.asarray(x, dtype=np.float64)
    return float(fn(x)) if np.isfinite(x).any() else np.nan


def summarize(rows):
    nm = np.array([r["nme"] for r in rows])
    refused = np.array([r["refused"] for r in rows])
    fail = refused | (np.nan_to_num(nm, nan=1.0) > FAIL_NME)
    conf = np.array([r["conf"] for r in rows])
    err = np.array([r["err"] for r in rows if not r["refused"]]).reshape(-1, 68)
    e2d = np.array([r["e2d"] for r in rows if not r["refused"]]).reshape(-1, 68)
    g = {k: _nan(np.nanmean, err[:, v]) for k, v in GROUPS.items()}
    g2 = {k: _nan(np.nanmean, e2d[:, v]) for k, v in GROUPS.items()}
    em = np.concatenate([GROUPS["eyes"], GROUPS["mouth"]])
    off = sum(1 for r in rows if r["off_piece"][em].any())
    worst_em, worst_pts = np.nan, ""
    if err.size:
        worst_em = _nan(np.nanmax, [_nan(np.nanmean, e) for e in err[:, em]])
        per_pt = np.array([_nan(np.nanmean, err[:, k]) for k in em])
        top = em[np.argsort(-np.nan_to_num(per_pt, nan=-1.0), kind="stable")[:3]]
        worst_pts = ", ".join(f"{k}: {_nan(np.nanmean, err[:, k]):.1f}" for k in top)
    return {"n": len(rows), "nme_mean": _nan(np.nanmean, nm),
            "nme_median": _nan(np.nanmedian, nm), "nme_max": _nan(np.nanmax, nm),
            "fail": int(fail.sum()), "refused": int(refused.sum()),
            "conf_min": conf.min(), "conf_median": float(np.median(conf)),
            "groups": g, "groups2d": g2,
            "worst_em": worst_em, "worst_pts": worst_pts, "off_piece": off,
            "ms_detect": _nan(np.nanmedian, [r["ms_detect"] for r in rows]),
            "ms_detect_max": _nan(np.nanmax, [r["ms_detect"] for r in rows]),
            "ms_locate": np.mean([r["ms_locate"] for r in rows]),
            "views": np.mean([r["views"] for r in rows]),
            "non_z": sum(1 for r in rows if r["view"] not in ("+Z", "refused"))}


def print_tables(results, oracle):
    print("\n### 2D detection (detector points vs projected ground-truth vertices)\n")
    print("| set | n | NME mean | NME median | NME max | fail (NME>10 % or refused) | refused |"
          " conf min | conf median | views ≠ +Z | detect ms (+Z) median / max | locate ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, rows in results.items():
        s = summarize(rows)
        print(f"| {name} | {s['n']} | {fmt(s['nme_mean'], pct=True)} | "
              f"{fmt(s['nme_median'], pct=True)} | {fmt(s['nme_max'], 1, pct=True)} | "
              f"{s['fail']} ({100 * s['fail'] / s['n']:.0f} %) | {s['refused']} | "
              f"{s['conf_min']:.3f} | {s['conf_median']:.3f} | {s['non_z']} | "
              f"{s['ms_detect']:.0f} / {s['ms_detect_max']:.0f} | {s['ms_locate']:.0f} |")
    cols = list(GROUPS)
    print("\n### 2D error per group (mean point error / outer-eye-corner distance, detector)\n")
    print("| set | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name, rows in results.items():
        s = summarize(rows)
        print(f"| {name} | " + " | ".join(fmt(s["groups2d"][c], pct=True) for c in cols) + " |")
    for title, res in (("detector", results), ("oracle: ground-truth pixels", oracle)):
        print(f"\n### 3D error after inverse Z-buffer and eye/mouth correction, mm ({title})\n")
        print("| set | n | " + " | ".join(cols) + " | worst face eyes+mouth | worst eye/mouth "
              "points (iBUG id: mm) | faces with eye/mouth points on another piece |")
        print("|---|---|" + "---|" * (len(cols) + 3))
        for name, rows in res.items():
            if not rows:
                continue
            s = summarize(rows)
            n_ok = s["n"] - s["refused"]
            print(f"| {name} | {n_ok} | " + " | ".join(fmt(s["groups"][c]) for c in cols)
                  + f" | {fmt(s['worst_em'])} | {s['worst_pts']} | {s['off_piece']} |")


def print_targets(results, good_min, bad_max):
    """The issue's targets, measured."""
    summ = {k: summarize(v) for k, v in results.items()}
    rows = []
    for k in ("frontal", "yaw ±10°", "yaw ±20°"):
        s = summ[f"ICT held-out, {k}"]
        rows.append((f"ICT held-out {k}: NME ≤ 1.0 %, no failure",
                     f"{fmt(s['nme_mean'], 3, pct=True)}, {s['fail']} fail",
                     s["nme_mean"] <= 0.01 and s["fail"] == 0))
    s = summ["MediaPipe canonical, frontal"]
    rows.append(("canonical face (MediaPipe, frontal): NME ≤ 5 %, no failure",
                 f"{fmt(s['nme_mean'], pct=True)}, {s['fail']} fail",
                 s["nme_mean"] <= 0.05 and s["fail"] == 0))
    for name, s in summ.items():
        e, m = s["groups"]["eyes"], s["groups"]["mouth"]
        rows.append((f"{name}: eyes and mouth ≤ 1.5 mm mean (3D)",
                     f"eyes {fmt(e)}, mouth {fmt(m)} mm",
                     bool(np.isfinite(e) and np.isfinite(m) and e <= 1.5 and m <= 1.5)))
    rows.append(("confidence separates provoked failures from good faces",
                 f"min good {good_min:.3f} vs max bad {bad_max:.3f}", good_min > bad_max))
    all_ms = [r["ms_detect"] for v in results.values() for r in v]
    det_med = _nan(np.nanmedian, all_ms)
    det_max = np.nanmax([s["ms_detect_max"] for s in summ.values()])
    rows.append(("detection with checks ≤ 100 ms per face (+Z detect call)",
                 f"median {det_med:.0f} ms, max {det_max:.0f} ms (machine load: see header)",
                 det_max <= 100.0))
    print("\n### Targets (issue 3)\n")
    print("| target | measured | met |")
    print("|---|---|---|")
    for t, m, ok in rows:
        print(f"| {t} | {m} | {'yes' if ok else '**no**'} |")


# ----------------------------------------------------------------------------- main


def run_failures(sets, detector, lcfg, rcfg, n):
    """Provoked failures -> dict name -> list of (conf +Z, best conf, refused, view)."""
    out = {}

    def one(key, m, canon, gt=None):
        r = measure(m, canon, gt if gt is not None else np.zeros(68, np.int64), detector,
                    lcfg, rcfg)
        out.setdefault(key, []).append(r)

    for i in range(n):
        m, c, gt = sets.face(190_000 + i)
        one("ICT head upside down (roll 180°)", m, c @ roll_matrix(180.0), gt)
        m, c, gt = sets.face(191_000 + i)
        one("ICT head from the back (yaw 180°)", m, c @ yaw_matrix(180.0), gt)
        rng = np.random.default_rng([HELDOUT_STREAM, 192_000 + i])
        p, t = sphere_mesh(radii=(1.0, rng.uniform(0.9, 1.4), rng.uniform(0.7, 1.1)))
        mm = FaceMesh.from_triangles(p, t, name=f"/Bad/sphere{i}")
        one("sphere / ellipsoid", mm, canonical_frame(p).to_canonical(p))
        p, t = sphere_mesh(lumps=0.6, seed=193_000 + i)
        mm = FaceMesh.from_triangles(p, t, name=f"/Bad/blob{i}")
        one("random blob", mm, canonical_frame(p).to_canonical(p))
        p, t = sphere_mesh(n=48, radii=(4.5, 9.0, 1.5), lumps=0.35, seed=194_000 + i,
                           octaves=12)  # cm: a hand-sized flat lumpy slab
        mm = FaceMesh.from_triangles(p, t, name=f"/Bad/lumpy{i}")
        one("hand-sized lumpy mesh (9×18×3 cm)", mm, canonical_frame(p).to_canonical(p))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-set", type=int, default=20, help="faces per held-out ICT set")
    ap.add_argument("--oracle", type=int, default=5,
                    help="faces per ICT set also run with ground-truth pixels (0 = none)")
    ap.add_argument("--failures", type=int, default=4, help="inputs per provoked-failure kind")
    ap.add_argument("--resolution", type=int, default=RenderConfig().resolution)
    ap.add_argument("--model", default="", help="SDM model file (default: the shipped one)")
    ap.add_argument("--stylized-model", default="",
                    help="stylized fallback cascade (default: the shipped one)")
    ap.add_argument("--no-fallback", action="store_true",
                    help="the human cascade alone (landmarks.stylized_fallback false)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    t_all = time.perf_counter()
    load0 = os.getloadavg()[0]
    lcfg = LandmarkConfig(stylized_model=a.stylized_model, stylized_fallback=not a.no_fallback)
    rcfg = RenderConfig(resolution=a.resolution)
    detector = get_detector("sdm", a.model, lcfg)
    from facedt_usd.landmarks.sdm import DEFAULT_MODEL

    model_path = Path(a.model) if a.model else DEFAULT_MODEL
    digest = hashlib.sha256(model_path.read_bytes()).hexdigest()[:12]
    mtime = time.strftime("%Y-%m-%d %H:%M", time.gmtime(model_path.stat().st_mtime))

    sets = ICTSets()
    n = a.per_set
    alt = [1 if i % 2 == 0 else -1 for i in range(n)]
    ict_sets = {
        "ICT held-out, frontal": dict(),
        "ICT held-out, yaw ±10°": dict(yaw=10.0),
        "ICT held-out, yaw ±20°": dict(yaw=20.0),
        "ICT held-out, yaw ±30°": dict(yaw=30.0),
        "ICT held-out, 2σ identities": dict(sigma=2.0),
        "ICT held-out, expressions (jawOpen + 1-3)": dict(expression=True),
        "ICT held-out, Face-only mask (no eyeballs)": dict(mask=True),
        "ICT held-out, low-poly mask (~1,200 vertices), frontal": dict(mask=True, lowpoly=1200),
        "ICT held-out, low-poly mask (~1,200 vertices), yaw ±20°": dict(mask=True, lowpoly=1200,
                                                                       yaw=20.0),
        "diagnostic: ICT held-out, frontal, transparent shells not drawn": dict(shells=False),
    }
    results, oracle = {}, {}
    for k, (name, kw) in enumerate(ict_sets.items()):
        rows, orows = [], []
        for i in range(n):
            kw2 = dict(kw)
            tm = None if kw2.pop("shells", True) else sets.no_shells
            if "yaw" in kw2:
                kw2["yaw"] = kw2["yaw"] * alt[i]
            # the diagnostic set re-uses the frontal set's heads
            seed = 100_000 + 1000 * (0 if tm is not None else k) + i
            m, canon, gt = sets.face(seed, **kw2)
            rows.append(measure(m, canon, gt, detector, lcfg, rcfg, triangle_mask=tm))
            if i < a.oracle:
                orows.append(measure(m, canon, gt, detector, lcfg, rcfg, oracle=True,
                                     triangle_mask=tm))
        results[name] = rows
        oracle[name] = orows

    for label, (m, canon, gt) in (("MediaPipe canonical", mediapipe_face()),
                                  ("Blender export (ICT neutral)", blender_face(sets.lm))):
        results[f"{label}, frontal"] = [measure(m, canon, gt, detector, lcfg, rcfg)]
        oracle[f"{label}, frontal"] = [measure(m, canon, gt, detector, lcfg, rcfg, oracle=True)]
        posed = [canon @ yaw_matrix(y) for y in (10.0, -10.0, 20.0, -20.0)]
        results[f"{label}, yaw ±10°/±20°"] = [measure(m, c, gt, detector, lcfg, rcfg)
                                             for c in posed]
        oracle[f"{label}, yaw ±10°/±20°"] = [measure(m, c, gt, detector, lcfg, rcfg, True)
                                            for c in posed]

    bad = run_failures(sets, detector, lcfg, rcfg, a.failures)
    total = time.perf_counter() - t_all

    print(f"\n## Landmark 3D benchmark: model {model_path.name} (sha256 {digest}…, {mtime} UTC), "
          f"{rcfg.resolution} px, min_confidence {lcfg.min_confidence}, {n} faces per ICT set, "
          f"oracle on {a.oracle}; load average {load0:.1f} at start, {os.getloadavg()[0]:.1f} at "
          f"end on {os.cpu_count()} cores")
    print_tables(results, oracle)

    print("\n### Provoked failures (confidence: +Z render; best = max over every view tried)\n")
    print("| input | n | conf +Z max | best-view conf max | refused | views kept when not "
          "refused |")
    print("|---|---|---|---|---|---|")
    worst_bad = 0.0
    for name, rows in bad.items():
        cz = max(r["conf_z"] for r in rows)
        cb = max(r["conf"] if r["refused"] else max(r["conf"], r["conf_z"]) for r in rows)
        ref = sum(r["refused"] for r in rows)
        kept = sorted({r["view"] for r in rows if not r["refused"]})
        back = "back" in name
        # from the back, views that turn the head round legitimately see the face
        worst_bad = max(worst_bad, cz if back else cb)
        note = ""
        if back and kept:
            ok = [r for r in rows if not r["refused"]]
            note = (f" (face recovered, inner46 3D "
                    f"{np.nanmean([np.nanmean(r['err'][GROUPS['inner46']]) for r in ok]):.1f} mm)")
        print(f"| {name} | {len(rows)} | {cz:.3f} | {cb:.3f} | {ref}/{len(rows)} | "
              f"{', '.join(kept) or '–'}{note} |")
    good = [r["conf"] for rows in results.values() for r in rows]
    gmin = min(good)
    print(f"\nseparation: min good-face confidence {gmin:.3f} (over {len(good)} faces) vs max "
          f"provoked-failure confidence {worst_bad:.3f} (back of head: +Z view only): "
          f"{'no overlap' if gmin > worst_bad else 'OVERLAP'}; threshold "
          f"{lcfg.min_confidence}")
    print_targets(results, gmin, worst_bad)
    print(f"\ntotal runtime {total:.0f} s")


if __name__ == "__main__":
    main()
