"""End-to-end benchmark on the shared ICT data (prints tables; not part of the test run).

    python tests/bench/pipeline.py [--cell 0.35] [--resolution 512] [--renders 40]

Source: ICT identity A, the full 26,719-vertex head with all 17 pieces and all 57 expressions as
sparse UsdSkel BlendShapes (Y-up, centimetres). Target: identity B re-meshed by quadric decimation
(another topology), in metres and Z-up. The stage goes through the real product path
(``api.process``): once with detected landmarks, once with ICT's ground-truth landmark ids given
as a landmarks JSON. The authored BlendShapes are read back from the output wrapper and compared
with the ground truth (the ICT delta interpolated where each re-meshed vertex lies on B's
surface) over the skin (Face + HeadAndNeck) in mm. Then the detector's 2D NME on held-out
ICT renders.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "examples"))

import ictdata  # noqa: E402

import facedt_usd.api  # noqa: E402,F401  (registers the schema before any stage is made)

ALL = tuple(str(n) for n in np.load(ictdata.shared_data() / "ict-facekit" / "ict_facekit.npz")[
    "component_names"])


def build_stage(folder: Path, target_vertices: int):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    ict = ictdata.load_ict()
    n = len(ict["neutral"])
    keep = np.ones(n, dtype=bool)
    ids, counts, indices = ictdata.polygons_subset(ict, keep)
    assert len(ids) == n
    head_a = ictdata.random_identity(ict, 1)
    head_b = ictdata.random_identity(ict, 2)
    names = [str(x) for x in ict["expression_names"]]
    labels = ictdata.component_labels(ict)
    tris = ictdata.triangulate(counts, indices)
    tgt_m, new_tris = ictdata.decimate(head_b, tris, target_vertices)
    from facedt_usd.mesh import vertex_normals
    s_tri, s_bary, _ = ictdata.closest_on_surface(head_b, tris, tgt_m, k=48,
                                                  query_normals=vertex_normals(tgt_m, new_tris))

    stage = Usd.Stage.CreateNew(str(folder / "bench.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    src_root = UsdSkel.Root.Define(stage, "/World/Source")
    xf = UsdGeom.Xformable(src_root.GetPrim())
    xf.AddTranslateOp().Set(Gf.Vec3d(-0.3, 0, 0))
    xf.AddRotateXOp().Set(90.0)
    xf.AddScaleOp().Set(Gf.Vec3f(0.01, 0.01, 0.01))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Source/Head")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(head_a.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    paths = []
    for name, d in zip(names, ict["expression_modes"]):
        mv = np.flatnonzero(np.linalg.norm(d, axis=1) > 1e-6)
        bs = UsdSkel.BlendShape.Define(stage, f"/World/Source/Head/{name}")
        bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(d[mv].astype(np.float32)))
        bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(mv.astype(np.int32)))
        paths.append(bs.GetPath())
    binding.CreateBlendShapesAttr(Vt.TokenArray(names))
    binding.CreateBlendShapeTargetsRel().SetTargets(paths)
    skel = UsdSkel.Skeleton.Define(stage, "/World/Source/Skel")
    skel.CreateJointsAttr(Vt.TokenArray([]))
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])

    tgt_pts = np.stack([tgt_m[:, 0], -tgt_m[:, 2], tgt_m[:, 1]], axis=1) * 0.01
    tm = UsdGeom.Mesh.Define(stage, "/World/Target/Head")
    tm.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(tgt_pts.astype(np.float32)))
    tm.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(new_tris), 3, np.int32)))
    tm.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(new_tris.ravel().astype(np.int32)))
    UsdGeom.Xformable(tm.GetPrim()).AddTranslateOp().Set(Gf.Vec3d(0.3, 0, 0))
    stage.GetRootLayer().Save()
    del Sdf

    # target-local ground-truth offsets: the ICT deltas sampled where each new vertex lies on B
    deltas = ictdata.sample(ict["expression_modes"], tris, s_tri, s_bary)
    gt = np.stack([deltas[..., 0], -deltas[..., 2], deltas[..., 1]], axis=-1) * 0.01
    tri_label = labels[tris[s_tri, 0]]
    skin = np.isin(tri_label, [ALL.index("Face"), ALL.index("HeadAndNeck")])
    # ground-truth landmark ids on the target: the re-meshed skin vertex nearest each ICT
    # landmark (a shell vertex in front of the lids can be nearer)
    lm = ict["landmarks68"].astype(np.int64)
    sk = np.flatnonzero(skin)
    gt_t = np.array([int(sk[np.argmin(np.linalg.norm(tgt_m[sk] - head_b[i], axis=1))])
                     for i in lm])
    return {
        "path": folder / "bench.usda", "names": names, "gt": gt, "skin": skin,
        "landmarks_json": {"/World/Source/Head": lm.tolist(), "/World/Target/Head": gt_t.tolist()},
        "n_source": n, "n_target": len(tgt_m),
    }


def read_shapes(wrapper: str, prim: str, n: int) -> dict:
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(wrapper)
    mesh = stage.GetPrimAtPath(prim)
    b = UsdSkel.BindingAPI(mesh)
    names = list(b.GetBlendShapesAttr().Get())
    targets = b.GetBlendShapeTargetsRel().GetTargets()
    out = {}
    for name, path in zip(names, targets):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        off = np.asarray(bs.GetOffsetsAttr().Get(), dtype=np.float64)
        idx = bs.GetPointIndicesAttr().Get()
        dense = np.zeros((n, 3))
        if idx is not None and len(idx):
            dense[np.asarray(idx)] = off
        elif len(off) == n:
            dense = off
        out[name] = dense
    return out


def run(setup: dict, outdir: Path, use_gt: bool, resolution: int):
    from facedt_usd import api

    lj = None
    if use_gt:
        lj = outdir.with_suffix(".landmarks.json")
        lj.write_text(json.dumps(setup["landmarks_json"]))
    t0 = time.perf_counter()
    report = api.process(str(setup["path"]), str(outdir), source="/World/Source/Head",
                         targets=["/World/Target/Head"],
                         options={"render.resolution": resolution, "output.review": not use_gt},
                         landmarks_json=str(lj) if lj else None)
    wall = time.perf_counter() - t0
    shapes = read_shapes(report.path("wrapper"), "/World/Target/Head", setup["n_target"])
    return report, wall, shapes


def errors(setup: dict, shapes: dict):
    skin = setup["skin"]
    rows = {}
    for k, name in enumerate(setup["names"]):
        err = np.linalg.norm(shapes[name] - setup["gt"][k], axis=1)[skin] * 1000.0
        moving = np.linalg.norm(setup["gt"][k], axis=1)[skin] * 1000.0 > 0.1
        rows[name] = (err.mean(), err.max(), err[moving].mean() if moving.any() else 0.0)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target-vertices", type=int, default=10_000,
                    help="vertex count of the re-meshed target")
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--renders", type=int, default=40, help="held-out renders for the NME")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        setup = build_stage(tmp, args.target_vertices)
        print(f"stage: source {setup['n_source']} points, 57 shapes; target "
              f"{setup['n_target']} points (re-meshed, metres, Z-up); built in "
              f"{time.perf_counter() - t0:.1f} s\n")
        results = {}
        for label, gt in (("detected", False), ("ground-truth ids", True)):
            rep, wall, shapes = run(setup, tmp / label.replace(" ", "_"), gt, args.resolution)
            results[label] = (rep, wall, errors(setup, shapes))
        print("| stage | detected (s) | ground-truth ids (s) |")
        print("|---|---|---|")
        keys = sorted(set(results["detected"][0].timings) | set(
            results["ground-truth ids"][0].timings))
        for k in keys:
            a = results["detected"][0].timings.get(k, float("nan"))
            b = results["ground-truth ids"][0].timings.get(k, float("nan"))
            print(f"| {k} | {a:.3f} | {b:.3f} |")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        print(f"\npeak memory (whole benchmark process): {peak:.0f} MiB\n")
        det, gtr = results["detected"][2], results["ground-truth ids"][2]
        print("| shape | detected mean mm | detected max mm | gt-ids mean mm | gt-ids max mm |"
              " ratio (moving) |")
        print("|---|---|---|---|---|---|")
        for name in setup["names"]:
            a, b = det[name], gtr[name]
            ratio = a[2] / b[2] if b[2] > 0 else float("nan")
            print(f"| {name} | {a[0]:.3f} | {a[1]:.2f} | {b[0]:.3f} | {b[1]:.2f} | {ratio:.2f} |")
        ma = np.mean([v[0] for v in det.values()])
        mb = np.mean([v[0] for v in gtr.values()])
        xa = np.max([v[1] for v in det.values()])
        xb = np.max([v[1] for v in gtr.values()])
        print(f"| **all** | {ma:.3f} | {xa:.2f} | {mb:.3f} | {xb:.2f} | {ma / mb:.2f} |")
        conf = {p: f["confidence"] for p, f in results["detected"][0].faces.items()}
        print(f"\nlandmark confidence: {conf}")
    nme_table(args.renders)


def nme_table(count: int):
    """2D NME of the built-in detector on held-out ICT renders (frontal)."""
    try:
        from tests.bench.detector import heldout_nme
    except ImportError as exc:
        print(f"\n(detector NME skipped: {exc})")
        return
    heldout_nme(count)


if __name__ == "__main__":
    main()
