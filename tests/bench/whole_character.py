"""A face that is the top of a whole character modelled as one mesh (not collected by pytest).

    python tests/bench/whole_character.py [--out DIR] [--body 6] [--width 1.5]
        [--options key=value ...]

The shot: the demo's source face and, as the target, one Mesh holding the demo's target head
(``examples/demo/target_head.usdc``) and a body: a box ``--body`` head heights tall below the
chin, ``--width`` x the head's width and depth, as a character exported in one piece. Three
runs through ``facedt_usd.api.landmarks`` (the landmark step alone, review images on): the
head alone, the head on the body without help (docs/landmarks.md "Whole characters"), and the
head on the body with five seeds (the head alone's eye centroids, nose tip and mouth
corners). ``--options`` are settings for every run (``landmarks.detect_max_triangles=5000``:
the same meshes through the dense path, a decimated copy for detection). Each row gives the
exit, the view kept, its confidence, how many of the 68 vertex ids
(and of the 12 eye and 20 mouth ids) are those of the head alone, and how far (mm) its eye,
mouth and inner-46 points lie from the head alone's.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from facedt_usd import api  # noqa: E402
from facedt_usd.errors import FaceDTError  # noqa: E402
from facedt_usd.landmarks.ibug import mask  # noqa: E402

DEMO = ROOT / "examples" / "demo"
_SOURCE = ("def \"Source\" (prepend references = @{src}@) {{\n"
           "    float xformOp:rotateX = 90\n    float3 xformOp:scale = (0.01, 0.01, 0.01)\n"
           "    double3 xformOp:translate = (-0.2, 0, 0)\n"
           "    uniform token[] xformOpOrder = [\"xformOp:translate\", \"xformOp:rotateX\", "
           "\"xformOp:scale\"]\n}}\n")


def head_arrays():
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(DEMO / "target_head.usdc"))
    prim = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    m = UsdGeom.Mesh(prim)
    return (np.asarray(m.GetPointsAttr().Get(), np.float64),
            np.asarray(m.GetFaceVertexCountsAttr().Get(), np.int64),
            np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64),
            str(UsdGeom.GetStageUpAxis(stage)), float(UsdGeom.GetStageMetersPerUnit(stage)))


def write_shot(folder: Path, body: float | None, width: float = 1.5) -> Path:
    """The shot with the target head alone (``body`` None) or on a body."""
    from pxr import Gf, Usd, UsdGeom, Vt

    p, counts, idx, up, mpu = head_arrays()
    if body:
        ax = 2 if up == "Z" else 1
        lo, hi = p.min(0), p.max(0)
        h = float(hi[ax] - lo[ax])
        b_lo, b_hi = lo.copy(), hi.copy()
        b_lo[ax], b_hi[ax] = lo[ax] - body * h, lo[ax] + 0.1 * h
        for a in range(3):
            if a != ax:
                half = 0.5 * width * (hi[a] - lo[a])
                mid = 0.5 * (hi[a] + lo[a])
                b_lo[a], b_hi[a] = mid - half, mid + half
        corner = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
        box = b_lo + corner * (b_hi - b_lo)
        quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                          [1, 5, 7, 3]])
        idx = np.concatenate([idx, (quads + len(p)).ravel()])
        counts = np.concatenate([counts, np.full(6, 4)])
        p = np.vstack([p, box])
    folder.mkdir(parents=True, exist_ok=True)
    shot = folder / "shot.usda"
    stage = Usd.Stage.CreateNew(str(shot))
    stage.GetRootLayer().ImportFromString(
        f'#usda 1.0\n(\n    defaultPrim = "Shot"\n    metersPerUnit = {mpu}\n'
        f'    upAxis = "{up}"\n)\ndef Xform "Shot" {{\n'
        + _SOURCE.format(src=DEMO / "source_head.usdc") + "}\n")
    UsdGeom.Xform.Define(stage, "/Shot/Character")
    mesh = UsdGeom.Mesh.Define(stage, "/Shot/Character/Body")
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p.astype(np.float32)))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
    UsdGeom.Xformable(mesh).AddTranslateOp().Set(Gf.Vec3d(0.2, 0, 0))
    stage.GetRootLayer().Save()
    return shot


def run(shot: Path, out: Path, seeds=None, options=None):
    try:
        rep = api.landmarks(str(shot), str(out), source="/Shot/Source/Face",
                            targets=["/Shot/Character/Body"], seeds=seeds, options=options)
    except FaceDTError as exc:
        return {"exit": exc.exit_code, "view": "-", "confidence": float("nan"), "ids": None}
    face = rep.faces["/Shot/Character/Body"]
    return {"exit": 0, "view": face["view"], "confidence": face["confidence"],
            "ids": np.asarray(face["vertex_ids"])}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="")
    ap.add_argument("--body", type=float, default=6.0, help="body height in head heights")
    ap.add_argument("--width", type=float, default=1.5, help="body width and depth in the head's")
    ap.add_argument("--options", nargs="*", default=[], help="key=value settings")
    a = ap.parse_args(argv)
    opts = dict(kv.split("=", 1) for kv in a.options) or None
    tmp = tempfile.TemporaryDirectory(prefix="facedt-whole-")
    root = Path(a.out) if a.out else Path(tmp.name)
    head = run(write_shot(root / "head", None), root / "head" / "out", options=opts)
    if head["ids"] is None:
        print("the head alone was refused")
        return 1
    p = head_arrays()[0]
    ids = head["ids"]
    seeds = {"/Shot/Character/Body": {
        "eye_right": p[ids[36:42]].mean(0).tolist(), "eye_left": p[ids[42:48]].mean(0).tolist(),
        "nose_tip": int(ids[30]), "mouth_right": int(ids[48]), "mouth_left": int(ids[54])}}
    body = write_shot(root / "body", a.body, a.width)
    rows = [("head alone", head),
            ("head on a body", run(body, root / "body" / "out", options=opts)),
            ("head on a body, 5 seeds", run(body, root / "body" / "out_seeds", seeds, opts))]
    mm = head_arrays()[4] * 1000.0
    print(f"| case (body {a.body:g} head heights tall, {a.width:g} wide) | exit | view | "
          "confidence | ids as the head alone's: all / eyes / mouth | mm from the head "
          "alone's: eyes / mouth / inner 46 |")
    print("|---|---|---|---|---|---|")
    inner = mask("inner")
    for label, r in rows:
        if r["ids"] is None:
            print(f"| {label} | {r['exit']} | – | – | – | – |")
            continue
        got = r["ids"]
        d = np.linalg.norm(p[np.minimum(got, len(p) - 1)] - p[ids], axis=1) * mm
        d[(got < 0) | (got >= len(p))] = np.nan  # a point on the body
        same = (f"{int((got == ids).sum())} / {int((got[36:48] == ids[36:48]).sum())} / "
                f"{int((got[48:68] == ids[48:68]).sum())}")
        print(f"| {label} | {r['exit']} | {r['view']} | {r['confidence']:.3f} | {same} | "
              f"{np.nanmean(d[36:48]):.2f} / {np.nanmean(d[48:68]):.2f} / "
              f"{np.nanmean(d[inner]):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
