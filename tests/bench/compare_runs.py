"""Compare two `facedt-usd process` output folders: landmarks and the authored geometry.

    python tests/bench/compare_runs.py BASELINE_DIR NEW_DIR

Prints, per face of report.json, whether vertex_ids, detected_2d, refined_2d, used, view and
confidence are identical, and, for every points/offsets attribute of the delta layer
(``*.facedt.usdc``: every attribute, default and time samples), whether its values are bitwise
equal. Exit 1 on any difference.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def _layer_arrays(folder: Path) -> dict:
    """{"prim.attr@time": array} of every attribute value in the delta layer."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(next(folder.glob("*.facedt.usdc"))))
    out = {}

    def walk(spec):
        for prim in spec.nameChildren:
            for attr in prim.attributes:
                key = f"{prim.path}.{attr.name}"
                if attr.default is not None:
                    out[f"{key}@default"] = np.asarray(attr.default)
                for t in layer.ListTimeSamplesForPath(attr.path):
                    out[f"{key}@{t}"] = np.asarray(layer.QueryTimeSample(attr.path, t))
            walk(prim)

    walk(layer.pseudoRoot)
    return out


def main(argv=None) -> int:
    a, b = (Path(p) for p in (argv or sys.argv[1:]))
    ra, rb = (json.loads((p / "report.json").read_text()) for p in (a, b))
    bad = 0
    for face, fa in ra["faces"].items():
        fb = rb["faces"].get(face)
        if fb is None:
            print(f"{face}: missing in {b}")
            bad += 1
            continue
        for key in ("vertex_ids", "detected_2d", "refined_2d", "used", "corrected", "view",
                    "confidence", "correction", "moved_onto_skin", "views_tried"):
            same = fa.get(key) == fb.get(key)
            bad += not same
            print(f"{face:40s} {key:16s} {'identical' if same else 'DIFFERENT'}")
    xa, xb = _layer_arrays(a), _layer_arrays(b)
    n_same = 0
    for key in sorted(set(xa) | set(xb)):
        same = key in xa and key in xb and xa[key].shape == xb[key].shape and \
            xa[key].tobytes() == xb[key].tobytes()
        n_same += same
        if not same:
            bad += 1
            print(f"DIFFERENT {key}")
    print(f"delta layer: {n_same} of {len(set(xa) | set(xb))} arrays bitwise identical")
    print("ALL IDENTICAL" if bad == 0 else f"{bad} differences")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
