"""Never a wrong face: the refusal corpus (not collected by pytest).

    python tests/bench/refusal_corpus.py [--quick] [--only NAME] [--resolution 512] [--model PATH]
        [--stylized] [--stylized-model PATH] [--no-fallback]

Every face mesh available (held-out ICT identities, the demo's source and target, MakeHuman,
the MediaPipe canonical face, the Blender export of ICT) is put through the product path
(``canonical_frame`` -> ``locate_landmarks`` with the shipped detector and the default
``LandmarkConfig``: the +Z view, the view search when it scores low) in variants that show no
face from +Z or show it wrongly:

* ``back``: the head turned 180 deg about +Y (the camera sees the back of the head);
* ``inside``: every triangle's winding reversed (normals flipped: a culled render shows the
  inside of the surface);
* ``inside-back``: both (the culled render from +Z is the hollow face seen from inside);
* ``double-back``: the back half of the skin removed (open at the back, as an anime head) and
  every triangle doubled with reversed winding (double-sided), turned 180 deg: from +Z the
  inside of the face shows through the opening;
* ``mirrored``: the points scaled by -1 in X (a legitimately mirrored character; its winding is
  now inward).

(``--stylized``: also the four stylized test characters of examples/stylized, reference = their
truth), plus non-faces (spheres, lumpy blobs, a box, the usdwg-morph cube and sphere). Each case is
*refused* (a ``LandmarkError``), *found* (accepted, eye and mouth centroids within 0.25 of the
eye distance of where the unmodified mesh has them, left and right not swapped) or *WRONG*
(accepted otherwise). For ``mirrored`` the expected right eye is the mirror image of the
original's left eye (the character's anatomical right eye is the one at canonical -X seen from
the front; docs/landmarks.md "Handedness"). Exit 1 if any case is WRONG.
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

from facedt_usd.config import LandmarkConfig, RenderConfig  # noqa: E402
from facedt_usd.errors import LandmarkError  # noqa: E402
from facedt_usd.frame import canonical_frame  # noqa: E402
from facedt_usd.landmarks.detector import get_detector  # noqa: E402
from facedt_usd.landmarks.ibug import EYE_LEFT, EYE_RIGHT, MOUTH_INNER, MOUTH_OUTER  # noqa: E402
from facedt_usd.landmarks.locate import locate_landmarks  # noqa: E402
from facedt_usd.mesh import FaceMesh  # noqa: E402
from tests.bench.landmarks3d import (  # noqa: E402
    ICTSets,
    blender_face,
    mediapipe_face,
    shared_data,
    sphere_mesh,
)

MOUTH = np.concatenate([MOUTH_OUTER, MOUTH_INNER])


def add_fallback_args(ap) -> None:
    """The stylized-fallback options shared by the landmark benchmarks."""
    ap.add_argument("--stylized-model", default="",
                    help="stylized fallback cascade (default: the shipped one)")
    ap.add_argument("--no-fallback", action="store_true",
                    help="the human cascade alone (landmarks.stylized_fallback false)")


def fallback_config(a, lcfg=None) -> LandmarkConfig:
    """``lcfg`` (default LandmarkConfig()) with the options of :func:`add_fallback_args`."""
    import dataclasses

    lcfg = LandmarkConfig() if lcfg is None else lcfg
    return dataclasses.replace(lcfg, stylized_model=a.stylized_model or lcfg.stylized_model,
                               stylized_fallback=lcfg.stylized_fallback and not a.no_fallback)
VARIANTS = ("back", "inside", "inside-back", "double-back", "mirrored")
TURN = np.diag([-1.0, 1.0, -1.0])  # row-vector rotation by 180 deg about +Y


def usd_meshes(path, under=None, name=None):
    """Every mesh of a USD file (under the prim path ``under``) merged in world space ->
    (FaceMesh, canonical points). Up axis from the stage."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    pts, counts, idx, base = [], [], [], 0
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or (under and not str(prim.GetPath()).startswith(under)):
            continue
        m = UsdGeom.Mesh(prim)
        p = np.asarray(m.GetPointsAttr().Get(), dtype=np.float64)
        l2w = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(
            Usd.TimeCode.Default()), dtype=np.float64)
        pts.append(p @ l2w[:3, :3] + l2w[3, :3])
        counts.append(np.asarray(m.GetFaceVertexCountsAttr().Get(), dtype=np.int64))
        idx.append(np.asarray(m.GetFaceVertexIndicesAttr().Get(), dtype=np.int64) + base)
        base += len(p)
    p = np.concatenate(pts)
    mesh = FaceMesh(p, np.concatenate(counts), np.concatenate(idx), name=name or str(path))
    up = str(UsdGeom.GetStageUpAxis(stage))
    fr = canonical_frame(p, None, up, mask=mesh.used_vertices, name=mesh.name)
    return mesh, fr.to_canonical(p)


def stylized_bases(folder):
    """The stylized test characters of examples/stylized/make_stylized.py (written into
    ``folder``): [(name, FaceMesh, canonical points, truth dict)], the truth dict holding the
    Skin's vertex ids of ``eye_right``, ``eye_left`` and ``mouth``."""
    import json

    sys.path.insert(0, str(ROOT / "examples" / "stylized"))
    import make_stylized

    out = []
    for name in make_stylized.CHARACTERS:
        make_stylized.write(Path(folder), name)
        truth = json.loads((Path(folder) / f"{name}.truth.json").read_text())
        m, canon = usd_meshes(Path(folder) / f"{name}.usda", name=f"/{name}")
        out.append((name, m, canon, truth))
    return out


def bases(quick: bool):
    """[(name, FaceMesh, canonical points, reference ids or None)]; reference ids are ground
    truth where the data has them (ICT, MediaPipe), else the unmodified mesh's detection."""
    ict = ICTSets()
    out = []
    for k in ((0,) if quick else (0, 1, 2)):
        m, canon, gt = ict.face(300_000 + k, sigma=1.0 if k < 2 else 2.0)
        out.append((f"ict-{k}", m, canon, gt))
    if quick:
        return out
    m, canon, gt = ict.face(300_010, mask=True)
    out.append(("ict-mask", m, canon, gt))
    demo = ROOT / "examples" / "demo" / "shot.usda"
    for under, label in (("/Shot/Source", "demo-source"), ("/Shot/Target", "demo-target")):
        m, canon = usd_meshes(demo, under, f"/{label}")
        out.append((label, m, canon, None))
    m, canon = usd_meshes(shared_data() / "makehuman-faceunits" / "neutral.usda",
                          name="/makehuman")
    out.append(("makehuman", m, canon, None))
    m, canon, gt = mediapipe_face()
    out.append(("mediapipe", m, canon, gt))
    m, canon, gt = blender_face(ict.lm)
    out.append(("blender-export", m, canon, gt))
    return out


def non_faces(quick: bool):
    """[(name, FaceMesh, canonical points)] of meshes that hold no face."""
    out = []
    specs = [("sphere", dict()), ("ellipsoid", dict(radii=(1.0, 1.3, 0.8))),
             ("blob", dict(lumps=0.25, seed=3)), ("blob-2", dict(lumps=0.35, seed=8))]
    for name, kw in specs[: 1 if quick else None]:
        p, t = sphere_mesh(**kw)
        m = FaceMesh.from_triangles(p, t, name=f"/{name}")
        out.append((name, m, canonical_frame(p, mask=m.used_vertices).to_canonical(p)))
    if quick:
        return out
    for f in ("AnimatedMorphCube.usdz", "AnimatedMorphSphere.usdz"):
        m, canon = usd_meshes(shared_data() / "usdwg-morph" / f, name=f"/{f}")
        out.append((f.split(".")[0], m, canon))
    return out


def variant(mesh: FaceMesh, canon: np.ndarray, kind: str):
    """(FaceMesh, canonical points, (n_case,) original vertex of each case vertex, mirrored)."""
    n = mesh.n_points
    tris = mesh.triangles
    same = np.arange(n)
    if kind == "back":
        return mesh, canon @ TURN, same, False
    if kind == "inside":
        return FaceMesh.from_triangles(canon, tris[:, ::-1], mesh.name), canon, same, False
    if kind == "inside-back":
        p = canon @ TURN
        return FaceMesh.from_triangles(p, tris[:, ::-1], mesh.name), p, same, False
    if kind == "double-back":
        used = canon[mesh.used_vertices]
        cut = 0.5 * (used[:, 2].min() + used[:, 2].max())
        front = tris[canon[tris].mean(axis=1)[:, 2] > cut]
        p = canon @ TURN
        return (FaceMesh.from_triangles(p, np.concatenate([front, front[:, ::-1]]), mesh.name),
                p, same, False)
    if kind == "mirrored":
        p = canon * [-1.0, 1.0, 1.0]
        return mesh.with_points(p), p, same, True
    raise ValueError(kind)


def centroids(points, ids):
    """(right eye, left eye, mouth) centroids (3,) of the valid ids, NaN if none."""
    out = []
    for grp in (EYE_RIGHT, EYE_LEFT, MOUTH):
        v = ids[grp]
        v = v[v >= 0]
        out.append(points[v].mean(axis=0) if len(v) else np.full(3, np.nan))
    return out


def judge(ref, got, mirrored):
    """'found' or 'WRONG ...' for accepted landmarks; ref/got: (R, L, M) in one frame."""
    r, lf, m = ref
    if mirrored:  # the character's right eye is the mirror image of the original's left
        r, lf = lf * [-1, 1, 1], r * [-1, 1, 1]
        m = m * [-1, 1, 1]
    eye = float(np.linalg.norm(r - lf))
    gr, gl, gm = got
    err = max(np.linalg.norm(gr - r), np.linalg.norm(gl - lf), np.linalg.norm(gm - m)) / eye
    swapped = np.linalg.norm(gr - lf) < np.linalg.norm(gr - r)
    if swapped:
        return f"WRONG (left/right swapped, {err:.2f})", err
    if not err <= 0.25:
        return f"WRONG (off by {err:.2f} eye distances)", err
    return "found", err


def run(quick=False, only=None, resolution=512, verbose=True, lcfg=None, model=None,
        stylized_dir=None):
    """Every case's (name, verdict, error, confidence, view, seconds, refusal message);
    ``stylized_dir``: also the stylized test characters (written there) as bases."""
    lcfg = LandmarkConfig() if lcfg is None else lcfg
    det = get_detector("sdm", model or "", lcfg)
    rcfg = RenderConfig(resolution=resolution)
    rows = []

    def attempt(name, m, p):
        t0 = time.perf_counter()
        try:
            res = locate_landmarks(m, p, det, lcfg, rcfg)
            return res, None, time.perf_counter() - t0
        except LandmarkError as exc:
            return None, str(exc), time.perf_counter() - t0

    every = bases(quick) + (stylized_bases(stylized_dir) if stylized_dir else [])
    for name, m, canon, gt in every:
        if only and only not in name:
            continue
        if gt is None:
            res, why, _ = attempt(name, m, canon)
            if res is None:
                print(f"{name}: the unmodified mesh is refused ({why[:80]}); skipped")
                continue
            gt = res.vertex_ids
        if isinstance(gt, dict):  # a stylized character's truth
            ref = [canon[np.asarray(gt[k])].mean(axis=0) for k in ("eye_right", "eye_left",
                                                                    "mouth")]
        else:
            ref = centroids(canon, np.asarray(gt))
        for kind in VARIANTS:
            cm, cp, orig, mirrored = variant(m, canon, kind)
            res, why, secs = attempt(name, cm, cp)
            if res is None:
                verdict, err, conf, view = "refused", np.nan, np.nan, "-"
            else:
                got = centroids(cp if mirrored else canon, orig[np.maximum(res.vertex_ids, 0)]
                                * (res.vertex_ids >= 0) - (res.vertex_ids < 0))
                verdict, err = judge(ref, got, mirrored)
                conf, view = res.confidence, res.view
            rows.append((f"{name} {kind}", verdict, err, conf, view, secs, why))
            if verbose:
                print(f"{name:15s} {kind:12s} {verdict:30s} view {view:14s} "
                      f"conf {conf:.2f} {secs:5.1f} s", flush=True)
    for name, m, p in non_faces(quick):
        if only and only not in name:
            continue
        for kind, (cm, cp) in (("as is", (m, p)), ("inside", (FaceMesh.from_triangles(
                p, m.triangles[:, ::-1], m.name), p))):
            res, why, secs = attempt(name, cm, cp)
            verdict = "refused" if res is None else "WRONG (a non-face accepted)"
            conf = np.nan if res is None else res.confidence
            view = "-" if res is None else res.view
            rows.append((f"{name} {kind}", verdict, np.nan, conf, view, secs, why))
            if verbose:
                print(f"{name:15s} {kind:12s} {verdict:30s} view {view:14s} conf {conf:.2f} "
                      f"{secs:5.1f} s", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one ICT head and one non-face")
    ap.add_argument("--only", default=None, help="only bases whose name contains this")
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--model", default=None, help="SDM model file (default: the shipped one)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a landmarks.* config key, e.g. --set check_views=false "
                         "--set inward_orientation=2 (never redraw inward pieces)")
    ap.add_argument("--stylized", action="store_true",
                    help="also the 4 stylized test characters (examples/stylized) as bases")
    add_fallback_args(ap)
    a = ap.parse_args(argv)
    import tempfile

    from facedt_usd.config import Config

    lcfg = Config.from_dict({f"landmarks.{kv.split('=')[0]}": kv.split("=", 1)[1]
                             for kv in a.set}).landmarks
    lcfg = fallback_config(a, lcfg)
    with tempfile.TemporaryDirectory() as tmp:
        rows = run(a.quick, a.only, a.resolution, lcfg=lcfg, model=a.model,
                   stylized_dir=tmp if a.stylized else None)
    n = len(rows)
    wrong = [r for r in rows if r[1].startswith("WRONG")]
    found = [r for r in rows if r[1] == "found"]
    print()
    print("| case | verdict | eye/mouth error (eye dist.) | confidence | view | s |")
    print("|---|---|---|---|---|---|")
    for case, verdict, err, conf, view, secs, _ in rows:
        e = "–" if not np.isfinite(err) else f"{err:.3f}"
        c = "–" if not np.isfinite(conf) else f"{conf:.2f}"
        print(f"| {case} | {verdict} | {e} | {c} | {view} | {secs:.1f} |")
    print(f"\n{n} cases: {len(found)} found, {n - len(found) - len(wrong)} refused, "
          f"{len(wrong)} WRONG")
    msgs = sorted({r[6].split(';')[0][:110] for r in rows if r[6]})
    print("refusal messages:\n  " + "\n  ".join(msgs))
    return 1 if wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
