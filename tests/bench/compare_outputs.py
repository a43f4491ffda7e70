"""Compare two facedt-usd output folders: the delta layers' geometry bitwise, the report's figures.

usage: python tests/bench/compare_outputs.py BASELINE_DIR NEW_DIR

Compares every attribute named points / offsets / pointIndices / normalOffsets (all time samples)
of the *.facedt.usdc layer(s), and every value of report.json (file paths: their names) except
timings (keys ending in ``_s``, ``seconds``, ``timings``, ``ms``) and the config listing.
Prints one line per difference and a summary; exit 1 when anything differs.
"""
import glob
import json
import os
import sys

import numpy as np
from pxr import Sdf

GEOM = ("points", "offsets", "pointIndices", "normalOffsets")
SKIP = ("timings", "seconds", "config", "provenance_config")


def layer_arrays(path):
    out = {}
    layer = Sdf.Layer.FindOrOpen(path)

    def visit(p):
        spec = layer.GetObjectAtPath(p)
        if isinstance(spec, Sdf.AttributeSpec) and p.name in GEOM:
            if spec.default is not None:
                out[str(p)] = np.asarray(spec.default)
            for t in layer.ListTimeSamplesForPath(p):
                out[f"{p}@{t}"] = np.asarray(layer.QueryTimeSample(p, t))

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return out


def walk(a, b, path, diffs, roots=("", "")):
    if isinstance(a, str) and isinstance(b, str):
        a, b = a.replace(roots[0], "<out>"), b.replace(roots[1], "<out>")
        if (a.startswith(("/", "<out>")) and b.startswith(("/", "<out>"))
                and os.path.splitext(a)[1] and os.path.splitext(b)[1]):
            a, b = os.path.basename(a), os.path.basename(b)  # file paths: the name only
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k in SKIP or k.endswith("_s") or k.endswith("_ms") or k == "ms":
                continue
            if path == "" and k == "provenance":
                continue
            if k not in a or k not in b:
                if path.startswith("provenance"):
                    continue
                diffs.append(f"report {path}/{k}: only in {'new' if k in b else 'baseline'}")
                continue
            walk(a[k], b[k], f"{path}/{k}", diffs, roots)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            diffs.append(f"report {path}: length {len(a)} vs {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            walk(x, y, f"{path}[{i}]", diffs, roots)
    elif a != b and not (isinstance(a, float) and isinstance(b, float) and np.isnan(a)
                         and np.isnan(b)):
        diffs.append(f"report {path}: {a!r} vs {b!r}")


def main(base, new):
    diffs = []
    n_arrays = 0
    for lb in sorted(glob.glob(os.path.join(base, "*.facedt.usdc"))):
        ln = os.path.join(new, os.path.basename(lb))
        if not os.path.exists(ln):
            diffs.append(f"missing layer {ln}")
            continue
        xa, xb = layer_arrays(lb), layer_arrays(ln)
        for k in sorted(set(xa) | set(xb)):
            if k not in xa or k not in xb:
                diffs.append(f"{k}: only in one layer")
                continue
            n_arrays += 1
            a, b = xa[k], xb[k]
            if a.shape != b.shape or a.dtype != b.dtype or a.tobytes() != b.tobytes():
                d = (np.abs(a.astype(float) - b.astype(float)).max()
                     if a.shape == b.shape else "shape")
                diffs.append(f"{k}: differs (max {d})")
    ra = json.load(open(os.path.join(base, "report.json")))
    rb = json.load(open(os.path.join(new, "report.json")))
    walk(ra, rb, "", diffs, (os.path.abspath(base), os.path.abspath(new)))
    for d in diffs[:60]:
        print(d)
    print(f"{n_arrays} geometry arrays compared, {len(diffs)} differences")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
