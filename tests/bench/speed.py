"""Benchmark: seconds and memory of the correspondence and the transfer, before/after side by side.

Run:  python tests/bench/speed.py [--before PATH] [--repeat 3] [--cases 8.7k] [--large 137k,548k]

Source: ICT identity A, the full 26,719-vertex head (17 pieces, 57 shapes). Targets: identity B,
the whole head re-meshed by quadric decimation (``8.7k``: about 8,700 vertices, the case of
issue 15), and large targets (``137k``, ``548k``, ``1M``: B decimated to 1/16 or 1/64 of that
and midpoint-subdivided two or three times, so every vertex lies on B's decimated surface).
Markers: ICT's 68 landmark ids on A and the nearest skin vertex of B's landmark positions on
the target, held through the fit ("held", as authored ids are) or released after the first fit
("released", as detected landmarks are).

Every measurement runs in its own process (``--worker``), once per code tree: this checkout
("after") and, with ``--before PATH``, another checkout of the product (e.g. a ``git worktree``
of the commit before a change), so both columns come from the same run on the same machine
load. Each case is repeated ``--repeat`` times and the median is printed (wall seconds and the
process's CPU seconds; the machine is shared, the CPU seconds are the steadier figure). The
large targets run the whole ``transfer_shapes`` once (correspondence + one factorization + 57
shapes + pieces) and report the process's peak RSS. ``uptime`` is printed before and after.

Needs the development dependency ``fast-simplification`` (``pip install -e '.[dev]'``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("FACEDT_SHARED_DATA", ROOT / ".." / "shared" / "data"))
SKIN_NAMES = ("Face", "HeadAndNeck")


# ---------------------------------------------------------------------------- the cases


def _subdivide(points, triangles):
    """Midpoint subdivision: (n + e, 3) points, (4 t, 3) triangles."""
    e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]],
                                triangles[:, [2, 0]]]), axis=1)
    ue, inv = np.unique(e, axis=0, return_inverse=True)
    inv = inv.ravel()
    m = len(triangles)
    mid = len(points) + np.arange(len(ue))
    ab, bc, ca = mid[inv[:m]], mid[inv[m:2 * m]], mid[inv[2 * m:]]
    a, b, c = triangles.T
    tri = np.concatenate([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc],
                          np.c_[ab, bc, ca]])
    return np.vstack([points, points[ue].mean(1)]), tri


def build_case(name: str, folder: Path) -> Path:
    """Write the case's arrays to ``folder/name.npz`` (made once, shared by the workers)."""
    out = folder / f"{name}.npz"
    if out.exists():
        return out
    sys.path.insert(0, str(ROOT / "examples"))
    import ictdata
    from scipy.spatial import cKDTree

    ict = ictdata.load_ict()
    keep = np.ones(len(ict["neutral"]), dtype=bool)
    _, counts, indices = ictdata.polygons_subset(ict, keep)
    tris = ictdata.triangulate(counts, indices)
    head_a = ictdata.random_identity(ict, 1)
    head_b = ictdata.random_identity(ict, 2)
    labels = ictdata.component_labels(ict)
    names = [str(x) for x in ict["component_names"]]
    skin_label = [names.index(s) for s in SKIN_NAMES]
    n_target = {"8.7k": 8700, "137k": 137_000, "548k": 548_000, "1M": 1_000_000}[name]
    levels = 0  # midpoint subdivisions after the decimation (each about x4 the vertices)
    while n_target / 4 ** levels > 0.8 * len(head_b):
        levels += 1
    tp, tt = ictdata.decimate(head_b, tris, n_target // 4 ** levels)
    for _ in range(levels):
        tp, tt = _subdivide(tp, tt)
    # target skin = vertices whose nearest B vertex is skin; landmarks: nearest skin vertex
    near = cKDTree(head_b).query(tp)[1]
    skin = np.flatnonzero(np.isin(labels[near], skin_label))
    lm = ict["landmarks68"].astype(np.int64)
    t_lm = skin[cKDTree(tp[skin]).query(head_b[lm])[1]]
    np.savez(out, source=head_a, counts=counts, indices=indices,
             offsets=ict["expression_modes"].astype(np.float64), target=tp,
             target_triangles=tt.astype(np.int64), source_markers=lm, target_markers=t_lm)
    return out


# ---------------------------------------------------------------------------- the worker


def _canonical(case):
    """Source and target FaceMesh in one canonical space, aligned, and the offsets."""
    from facedt_usd.frame import canonical_frame
    from facedt_usd.mesh import FaceMesh
    from facedt_usd.transfer import align_similarity

    a, b = case["source"], case["target"]
    fa, fb = canonical_frame(a), canonical_frame(b)
    ac, bc = fa.to_canonical(a), fb.to_canonical(b)
    sm, tm = case["source_markers"], case["target_markers"]
    m = align_similarity(ac[sm], bc[tm])
    ac = ac @ m[:3, :3] + m[3, :3]
    offs = np.einsum("snj,jk->snk", case["offsets"], fa.matrix[:3, :3] @ m[:3, :3])
    src = FaceMesh(ac, case["counts"], case["indices"], "A")
    tgt = FaceMesh.from_triangles(bc, case["target_triangles"], name="B")
    return src, tgt, offs


def worker(args) -> dict:
    sys.path.insert(0, str(Path(args.worker).resolve()))
    import facedt_usd
    from facedt_usd.config import CorrespondenceConfig
    from facedt_usd.transfer.correspondence import build_correspondence
    from facedt_usd.transfer.pieces import split_pieces

    assert Path(facedt_usd.__file__).resolve().is_relative_to(Path(args.worker).resolve())
    case = dict(np.load(args.case_file))
    src, tgt, offs = _canonical(case)
    sm, tm = case["source_markers"], case["target_markers"]
    hold = np.full(len(sm), args.hold == "held")
    out = {"target_vertices": int(tgt.n_points)}
    if args.mode == "correspondence":
        sp_, tp_ = split_pieces(src, sm), split_pieces(tgt, tm)
        ss, ts = sp_.skin_index[sm], tp_.skin_index[tm]
        ok = (ss >= 0) & (ts >= 0)
        _, first_s = np.unique(ss[ok], return_index=True)
        _, first_t = np.unique(ts[ok], return_index=True)
        idx = np.flatnonzero(ok)[np.intersect1d(first_s, first_t)]
        runs = []
        for _ in range(args.repeat):
            w0, c0 = time.perf_counter(), time.process_time()
            corr = build_correspondence(sp_.skin, tp_.skin, ss[idx], ts[idx],
                                        CorrespondenceConfig(), hold=hold[idx])
            runs.append({"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0,
                         **{k: v for k, v in corr.timings.items()}})
        out.update(runs=runs, steps=[s["solve"] for s in corr.stats["steps"]],
                   source_skin=int(sp_.skin.n_points), target_skin=int(tp_.skin.n_points),
                   unknowns=corr.stats["unknowns"])
    else:
        from facedt_usd.transfer import transfer_shapes

        w0, c0 = time.perf_counter(), time.process_time()
        res = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(),
                              hold_markers=hold)
        out.update(runs=[{"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0,
                          **{k: v for k, v in res.timings.items() if isinstance(v, float)},
                          **{f"corr_{k}": v for k, v in res.correspondence.timings.items()}}])
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


# ---------------------------------------------------------------------------- the table


def _run(root: Path, case_file: Path, mode: str, hold: str, repeat: int) -> dict | None:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(root),
           "--case-file", str(case_file), "--mode", mode, "--hold", hold,
           "--repeat", str(repeat)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        print(f"  ({root}: worker failed: {p.stderr.strip().splitlines()[-1:]})")
        return None
    return json.loads(p.stdout.strip().splitlines()[-1])


def _med(res, key):
    if res is None:
        return float("nan")
    vals = [r.get(key, float("nan")) for r in res["runs"]]
    return float(np.median(vals))


def uptime() -> str:
    """The machine's load line (``uptime``), "?" without the command."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "?"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", help="another checkout of the product for the 'before' column")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cases", default="8.7k", help="correspondence cases (8.7k)")
    ap.add_argument("--large", default="", help="large targets: 137k,548k,1M")
    ap.add_argument("--cache", default=str(Path("/tmp") / "facedt-speed-cases"))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--case-file", help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="correspondence", help=argparse.SUPPRESS)
    ap.add_argument("--hold", default="held", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    trees = [("after", ROOT)] + ([("before", Path(args.before))] if args.before else [])
    print(f"load before: {uptime()}")
    keys = ("wall", "cpu", "factorize_s", "solve_s", "closest_s", "build_s", "triangle_map_s")
    for name in [c for c in args.cases.split(",") if c]:
        cf = build_case(name, cache)
        for hold in ("held", "released"):
            res = {label: _run(root, cf, "correspondence", hold, args.repeat)
                   for label, root in trees}
            a = res["after"]
            print(f"\n### correspondence, ICT A (26,719 vertices) -> B re-meshed ({name}: "
                  f"{a['target_vertices'] if a else '?'} vertices), markers {hold}; median "
                  f"of {args.repeat}")
            if a:
                print(f"skins: source {a['source_skin']}, target {a['target_skin']} vertices")
            print("\n| seconds | " + " | ".join(lbl for lbl, _ in trees) + " |")
            print("|---|" + "---|" * len(trees))
            for k in keys:
                print(f"| {k} | " + " | ".join(f"{_med(res[lbl], k):.2f}" for lbl, _ in trees)
                      + " |")
            print("| steps | " + " | ".join(
                " ".join(res[lbl]["steps"]) if res[lbl] else "?" for lbl, _ in trees) + " |")
            print("| peak RSS MB | " + " | ".join(
                f"{res[lbl]['peak_rss_mb']:.0f}" if res[lbl] else "?" for lbl, _ in trees)
                + " |")
    lkeys = ("wall", "cpu", "correspondence_s", "corr_factorize_s", "corr_closest_s",
             "corr_triangle_map_s", "factorize_s", "solve_s", "pieces_s")
    for name in [c for c in args.large.split(",") if c]:
        cf = build_case(name, cache)
        res = {label: _run(root, cf, "transfer", "released", 1) for label, root in trees}
        a = res["after"]
        print(f"\n### transfer_shapes, ICT A -> B subdivided ({name}: "
              f"{a['target_vertices'] if a else '?'} vertices), 57 shapes, one run")
        print("\n| | " + " | ".join(lbl for lbl, _ in trees) + " |")
        print("|---|" + "---|" * len(trees))
        for k in lkeys:
            print(f"| {k} | " + " | ".join(f"{_med(res[lbl], k):.2f}" for lbl, _ in trees)
                  + " |")
        print("| peak RSS MB | " + " | ".join(
            f"{res[lbl]['peak_rss_mb']:.0f}" if res[lbl] else "?" for lbl, _ in trees) + " |")
    print(f"\nload after: {uptime()}")


if __name__ == "__main__":
    main()
