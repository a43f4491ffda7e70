"""Benchmark: seconds per face of the landmark step (issue 15), before/after side by side.

    python tests/bench/landmarks_speed.py [--before PATH] [--repeat 3] [--sizes demo,137k,548k]
        [--cache DIR]

What is timed is exactly what the pipeline's ``landmarks`` stage times
(``pipeline.prepare_faces``): one :func:`facedt_usd.landmarks.locate.locate_landmarks` call per
face at the default settings (render, detection with its view checks, ring search, lift, the
eye/mouth correction with its visibility render, the skin snap), on the welded face in its
canonical frame; the detector is loaded once before the clock starts (the pipeline loads it
once per run). Faces: ``demo`` = the two faces of ``examples/demo/shot.usda``; ``137k``,
``548k``, ``1M`` = the target head of ``tests/bench/scale.py`` at that size (identity B
decimated and midpoint-subdivided; needs the ``dev`` extra's fast-simplification to build).

Every (code tree, face) pair runs in its own process (``--worker``), ``--repeat`` calls each; the
table gives the median CPU seconds (``time.process_time``: the process's user + system time,
the steadier figure on a shared machine) and wall seconds per call, the child's peak RSS
(``resource.getrusage`` of that child), and whether the 68 vertex ids, the view and the
confidence are the same in both trees, and where they differ how far apart the two trees'
vertices lie (mm, the stage's metersPerUnit; used points, then eyes / mouth / nose / brows /
jaw). ``--before PATH`` is another checkout of the product
(e.g. ``git archive <commit> | tar -x -C PATH``); ``uptime`` is printed before and after.
A tree whose runs hold BLAS to one thread (``api._run``, docs/performance.md §5) is timed under
the same limit, as its pipeline runs it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "examples" / "demo" / "shot.usda"


def _case_stage(name: str, cache: Path) -> tuple[Path, list[str]]:
    """(stage, face prims) of a case; the scale.py stages are built once into ``cache``."""
    if name == "demo":
        return DEMO, ["/Shot/Source/Face", "/Shot/Target/Head"]
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "examples"))
    from tests.bench.scale import build, parse_sizes

    size = parse_sizes(name)[0]
    folder = cache / f"target_{size}"
    stage = folder / "bench.usda"
    if not stage.exists():
        folder.mkdir(parents=True, exist_ok=True)
        build(folder, size)
    return stage, ["/World/Target/Head"]


def worker(args) -> dict:
    """Time locate_landmarks on one face of the stage with the product at ``args.worker``."""
    sys.path.insert(0, str(Path(args.worker).resolve()))
    import facedt_usd
    from facedt_usd import api
    from facedt_usd.config import Config
    from facedt_usd.frame import canonical_frame
    from facedt_usd.landmarks.detector import get_detector
    from facedt_usd.landmarks.locate import locate_landmarks
    from facedt_usd.mesh import FaceMesh
    from facedt_usd.usd.read import inspect_job

    assert Path(facedt_usd.__file__).resolve().is_relative_to(Path(args.worker).resolve())
    job, _ = inspect_job(args.stage, args.source, [args.target] if args.target else None)
    welded, _ = api._welded(job)
    face = {f.prim_path: f for f in (welded.source, *welded.targets)}[args.face]
    cfg = Config()
    local = FaceMesh(face.points, face.face_vertex_counts, face.face_vertex_indices,
                     name=face.prim_path)
    frame = canonical_frame(face.points, face.local_to_world, welded.up_axis, welded.front,
                            mask=local.used_vertices, name=face.prim_path)
    detector = get_detector(cfg.landmarks.detector, cfg.landmarks.model, cfg.landmarks)
    runs, lm = [], None
    limit = contextlib.nullcontext()
    if hasattr(api, "_run_body"):  # this tree's runs hold BLAS to one thread (api._run)
        from threadpoolctl import threadpool_limits

        limit = threadpool_limits(limits=1, user_api="blas")
    with limit:
        for _ in range(args.repeat):
            runs.append(_timed(local, frame, face, detector, cfg, locate_landmarks))
    lm = runs[-1].pop("lm")
    for r in runs[:-1]:
        r.pop("lm")
    mpu = float(getattr(welded, "meters_per_unit", None) or 1.0)
    ok = lm.vertex_ids >= 0
    where = np.full((len(lm.vertex_ids), 3), np.nan)
    where[ok] = np.asarray(face.points, dtype=np.float64)[lm.vertex_ids[ok]] * 1000.0 * mpu
    return {"vertices": int(local.n_points), "triangles": int(len(local.triangles)),
            "runs": runs, "ids": lm.vertex_ids.tolist(), "view": lm.view,
            "mm": where.tolist(), "used": lm.used.tolist(),
            "confidence": float(lm.confidence),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _timed(local, frame, face, detector, cfg, locate_landmarks) -> dict:
    """One locate_landmarks call on a fresh mesh, as the pipeline has (its cached pieces and
    edges are not carried from one call to the next): wall and CPU seconds and the result."""
    mesh = local.with_points(frame.to_canonical(face.points))
    w0, c0 = time.perf_counter(), time.process_time()
    lm = locate_landmarks(mesh, mesh.points, detector, cfg.landmarks, cfg.render,
                          try_orientations=bool(cfg.landmarks.try_orientations))
    return {"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0, "lm": lm}


def _run(root: Path, stage: Path, face: str, source: str | None, target: str | None,
         repeat: int) -> dict | None:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(root), "--stage",
           str(stage), "--face", face, "--repeat", str(repeat)]
    if source:
        cmd += ["--source", source, "--target", target]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        print(f"  ({root}: worker failed: {p.stderr.strip().splitlines()[-1:]})")
        return None
    return json.loads(p.stdout.strip().splitlines()[-1])


_GROUPS = {"eyes": range(36, 48), "mouth": range(48, 68), "nose": range(27, 36),
           "brows": range(17, 27), "jaw": range(0, 17)}


def _shift(a, b) -> str:
    """Where the after tree's landmark vertices lie from the before tree's, in mm (the
    stage's metersPerUnit): the mean over the used points, then eyes / mouth / nose / brows /
    jaw means, the largest, and the two confidences; "" when the ids are the same."""
    if a is None or b is None or a["ids"] == b["ids"]:
        return ""
    d = np.linalg.norm(np.asarray(a["mm"]) - np.asarray(b["mm"]), axis=1)
    used = np.asarray(a["used"], bool) & np.isfinite(d)
    groups = " / ".join(f"{np.nanmean(d[list(g)]):.2f}" for g in _GROUPS.values())
    return (f"{np.mean(d[used]):.2f} used; {groups} (eyes / mouth / nose / brows / jaw); "
            f"max {np.nanmax(d):.2f}; conf {a['confidence']:.3f} / {b['confidence']:.3f}, "
            f"view {a['view']} / {b['view']}")


def main(argv=None) -> int:
    sys.path.insert(0, str(ROOT))
    from tests.bench.speed import uptime

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", help="another checkout of the product for the 'before' column")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="demo,137k,548k", help="demo, 137k, 548k, 1M")
    ap.add_argument("--cache", default=str(Path("/tmp") / "facedt-landmark-speed"))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--stage", help=argparse.SUPPRESS)
    ap.add_argument("--face", help=argparse.SUPPRESS)
    ap.add_argument("--source", help=argparse.SUPPRESS)
    ap.add_argument("--target", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    trees = [("after", ROOT)] + ([("before", Path(args.before))] if args.before else [])
    print(f"load before: {uptime()}")
    head = " | ".join(f"{lbl} CPU s | {lbl} wall s | {lbl} peak MB" for lbl, _ in trees)
    print(f"\nlocate_landmarks per face, default settings, median of {args.repeat} calls\n")
    print(f"| face | vertices | triangles | {head} | same ids/view | shift mm |")
    print("|---|---|---|" + "---|---|---|" * len(trees) + "---|---|")
    for name in [s for s in args.sizes.split(",") if s]:
        stage, faces = _case_stage(name, cache)
        src, tgt = (None, None) if name == "demo" else ("/World/Source/Head",
                                                        "/World/Target/Head")
        for face in faces:
            res = {lbl: _run(root, stage, face, src, tgt, args.repeat) for lbl, root in trees}
            a = res["after"]
            cells = [f"{name} {face.rsplit('/', 2)[-2]}",
                     f"{a['vertices']:,}" if a else "?", f"{a['triangles']:,}" if a else "?"]
            for lbl, _ in trees:
                r = res[lbl]
                if r is None:
                    cells += ["?", "?", "?"]
                    continue
                cells += [f"{np.median([x['cpu'] for x in r['runs']]):.3f}",
                          f"{np.median([x['wall'] for x in r['runs']]):.3f}",
                          f"{r['peak_rss_mb']:.0f}"]
            b = res.get("before")
            same = "" if b is None or a is None else (
                "yes" if (a["ids"], a["view"], a["confidence"]) == (b["ids"], b["view"],
                                                                   b["confidence"]) else "NO")
            print("| " + " | ".join(cells + [same, _shift(a, b)]) + " |", flush=True)
    print(f"\nload after: {uptime()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
