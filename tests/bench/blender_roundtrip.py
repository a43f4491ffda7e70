"""Blender round trip: the Blender-exported ICT head as source, another ICT identity as target,
the output wrapper imported by Blender 4.5 (bpy from PyPI, in its own virtual environment).

    python tests/bench/blender_roundtrip.py [--blender-python /path/to/venv-blender/bin/python]

Prints the number of shape keys Blender shows on the target and their largest position error
against the solver's offsets (read back from the authored BlendShapes). Needs a Python with
``bpy`` and ``usd-core`` (``python3.11 -m venv venv-blender && venv-blender/bin/pip install
bpy==4.5.* usd-core==26.11 numpy``); the transfer itself runs in this interpreter.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "examples"))

import ictdata  # noqa: E402

BLENDER_SIDE = textwrap.dedent('''
    import json, sys
    import numpy as np
    import bpy
    from pxr import Usd, UsdGeom, UsdSkel
    wrapper, prim, out = sys.argv[-3:]
    stage = Usd.Stage.Open(wrapper)
    mesh = stage.GetPrimAtPath(prim)
    n = len(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
    b = UsdSkel.BindingAPI(mesh)
    solver = {}
    for name, path in zip(b.GetBlendShapesAttr().Get(), b.GetBlendShapeTargetsRel().GetTargets()):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        d = np.zeros((n, 3))
        off = np.asarray(bs.GetOffsetsAttr().Get(), float)
        idx = bs.GetPointIndicesAttr().Get()
        if idx is not None and len(idx):
            d[np.asarray(idx)] = off
        else:
            d[:] = off
        solver[str(name)] = d
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=wrapper) == {"FINISHED"}
    objs = [o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys
            and len(o.data.vertices) == n and o.name == prim.rsplit("/", 1)[-1]]
    keys = objs[0].data.shape_keys.key_blocks
    basis = np.array([v.co[:] for v in keys[0].data])
    errs = {}
    for k in keys[1:]:
        co = np.array([v.co[:] for v in k.data])
        if k.name in solver:
            errs[k.name] = float(np.abs((co - basis) - solver[k.name]).max())
    json.dump({"blender": bpy.app.version_string, "keys": [k.name for k in keys[1:]],
               "errors": errs, "solver_shapes": len(solver),
               "max_offset": max(float(np.abs(v).max()) for v in solver.values())},
              open(out, "w"))
''')


def build_shot(folder: Path) -> Path:
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    export = ictdata.shared_data() / "blender-export" / "ict_head_57_shapekeys.usdc"
    ict = ictdata.load_ict()
    head_b = ictdata.random_identity(ict, 7)
    stage = Usd.Stage.CreateNew(str(folder / "blender_shot.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    shot = UsdGeom.Xform.Define(stage, "/Shot")
    stage.SetDefaultPrim(shot.GetPrim())
    src = stage.DefinePrim("/Shot/Source")
    src.GetReferences().AddReference(str(export))
    tgt = UsdGeom.Xform.Define(stage, "/Shot/Target")
    tgt.AddTranslateOp().Set(Gf.Vec3d(40, 0, 0))
    tgt.AddRotateXYZOp().Set(Gf.Vec3f(90, 0, 0))
    mesh = UsdGeom.Mesh.Define(stage, "/Shot/Target/Head")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(head_b.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(ict["face_vertex_counts"]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(ict["face_vertex_indices"]))
    stage.GetRootLayer().Save()
    del Sdf
    return folder / "blender_shot.usda"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blender-python", default=os.environ.get(
        "FACEDT_BLENDER_PYTHON", str(REPO.parent / "venv-blender" / "bin" / "python")))
    args = ap.parse_args()
    from facedt_usd import api

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        shot = build_shot(tmp)
        t0 = time.perf_counter()
        report = api.process(str(shot), str(tmp / "out"), source="/Shot/Source/ICTHead/ICTHead",
                             targets=["/Shot/Target/Head"])
        print(f"transfer: {time.perf_counter() - t0:.1f} s, landmark confidence "
              + ", ".join(f"{p}={f['confidence']:.2f}" for p, f in report.faces.items()))
        print(f"UsdValidation errors: {report.outputs['validation_errors']}; UsdSkel check: "
              f"{json.dumps(report.outputs.get('verify'))}")
        script = tmp / "blender_side.py"
        script.write_text(BLENDER_SIDE)
        result = tmp / "blender.json"
        r = subprocess.run([args.blender_python, str(script), report.path("wrapper"),
                            "/Shot/Target/Head", str(result)], capture_output=True, text=True)
        if r.returncode != 0:
            print(r.stdout[-2000:], r.stderr[-4000:])
            raise SystemExit(f"Blender side failed ({r.returncode})")
        data = json.loads(result.read_text())
        errs = data["errors"]
        print("\n| Blender | shape keys on target | matched to solver | max position error "
              "| largest offset |")
        print("|---|---|---|---|---|")
        print(f"| {data['blender']} | {len(data['keys'])} | {len(errs)} of "
              f"{data['solver_shapes']} | {max(errs.values()):.3g} | {data['max_offset']:.3g} |")


if __name__ == "__main__":
    main()
