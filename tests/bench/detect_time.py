"""Time of the built-in detector's +Z ``detect`` call with all its checks (not collected by pytest).

    python tests/bench/detect_time.py [--repeats 8] [--stylized] [--no-fallback]

Renders 4 held-out ICT heads frontal, 2 at 20° yaw and the MediaPipe canonical face at the
pipeline's default resolution, warms the detector up once per face, then times ``repeats``
calls each (three starts, the cascade, the perturbed re-runs, the mirror check and the
classifier). ``--stylized``: 6 held-out frontal anime / toon scenes instead (where the human
cascade refuses, the stylized fallback runs too: the time is both). Prints the machine's load
average with the table: run it on an idle machine to
measure the detector, not its neighbours.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import landmarks3d as L  # noqa: E402
from refusal_corpus import add_fallback_args, fallback_config  # noqa: E402

from facedt_usd.config import RenderConfig  # noqa: E402
from facedt_usd.landmarks.detector import get_detector  # noqa: E402
from facedt_usd.raster import render  # noqa: E402


def stylized_images(resolution: int, count: int = 6):
    """(name, image, valid) of held-out frontal ``anime`` / ``toon`` scenes (with ears, hair
    and hats) at ``resolution``: faces the stylized cascade is for."""
    from facedt_train.synth import HELDOUT_STREAM, ICTModel, make_scene

    ict = ICTModel(L.shared_data() / "ict-facekit" / "ict_facekit.npz")
    out = []
    for i in range(count):
        kind = ("anime", "toon")[i % 2]
        s = make_scene(ict, HELDOUT_STREAM, 600_000 + i, resolution=resolution, kind=kind,
                       yaw=0.0, accessories=True)
        out.append((f"{kind} {i}", s.image, s.valid))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--model", default=None, help="SDM model file (default: the shipped one)")
    ap.add_argument("--stylized", action="store_true",
                    help="time stylized heads (held-out anime / toon scenes the human cascade "
                         "refuses: both cascades run) instead of the human faces")
    add_fallback_args(ap)
    args = ap.parse_args()
    det = get_detector("sdm", args.model or "", fallback_config(args))
    rc = RenderConfig()
    if args.stylized:
        images = stylized_images(rc.resolution)
    else:
        sets = L.ICTSets()
        faces = [("ICT frontal", sets.face(100_000 + i)) for i in range(4)]
        faces += [("ICT yaw 20", sets.face(102_000 + i, yaw=20.0)) for i in range(2)]
        faces += [("MediaPipe", L.mediapipe_face())]
        images = []
        for name, (m, canon, _) in faces:
            r = render(canon, m.triangles, resolution=rc.resolution, margin=rc.margin)
            images.append((name, r.image, r.valid))
    load0 = os.getloadavg()[0]
    print("| face | median ms | max ms |\n|---|---|---|")
    allt = []
    for name, image, valid in images:
        d = det.detect(image, valid)
        name = f"{name} ({d.details.get('cascade', 'human')})"
        ts = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            det.detect(image, valid)
            ts.append((time.perf_counter() - t) * 1e3)
        allt += ts
        print(f"| {name} | {np.median(ts):.1f} | {max(ts):.1f} |")
    a = np.array(allt)
    print(f"\n{a.size} calls: median {np.median(a):.1f} ms, p95 {np.percentile(a, 95):.1f} ms, "
          f"max {a.max():.1f} ms; load average {load0:.2f} at start, "
          f"{os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
