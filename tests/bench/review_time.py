"""Time of the review (landmark images, shape images, page) on a real run, with and without
the shape images; prints a table.

    .venv/bin/python tests/bench/review_time.py [SHOT ...] [--set key=value ...]
        [--source PRIM] [--target PRIM ...]

Default shot: the demo (examples/demo/shot.usda). Each shot is run twice through
``facedt-usd process`` (``output.review_shapes`` off, then on) in a temporary folder; the
figures are the report's ``timings`` (seconds, wall clock). ``review`` is the whole review,
``review_shapes`` the shape images alone; ``cpu`` is this process's and its children's CPU time
for the run, which is less sensitive to other work on the machine than wall time.
Add ``--char DIR`` to also time the MakeHuman-style case of /work/shared/tools/char_case.py
(its report is read from ``OUT/run/report.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FACEDT = str(Path(sys.executable).with_name("facedt-usd"))


def timings(out: str) -> dict:
    """The run's stage timings: ``timings.json`` ("stages") beside the report, or the report's
    own ``timings`` (older layout)."""
    t = Path(out, "timings.json")
    if t.exists():
        return json.loads(t.read_text()).get("stages", {})
    return json.loads(Path(out, "report.json").read_text()).get("timings", {})


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(shot: str, out: str, sets: list[str], extra=()) -> tuple[dict, float]:
    args = [FACEDT, "process", shot, "-o", out, "-q", *extra]
    for s in sets:
        args += ["--set", s]
    c0 = _cpu()
    subprocess.run(args, check=True)
    rep = json.loads(Path(out, "report.json").read_text())
    rep["timings"] = timings(out)
    return rep, _cpu() - c0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("shots", nargs="*", default=[str(ROOT / "examples/demo/shot.usda")])
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--source", help="source prim (passed to facedt-usd)")
    ap.add_argument("--target", action="append", default=[], help="target prim(s)")
    ap.add_argument("--char", help="character folder for char_case.py (MakeHuman case)")
    a = ap.parse_args()
    print(f"{'case':<28} {'shapes':>6} {'review off':>10} {'review on':>10} {'shapes s':>9} "
          f"{'extra s':>8} {'cpu extra':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        extra = (["--source", a.source] if a.source else []) + [
            x for t in a.target for x in ("--target", t)]
        for shot in a.shots:
            off, c_off = run(shot, os.path.join(tmp, "off"), a.set + ["output.review_shapes=0"],
                             extra)
            on, c_on = run(shot, os.path.join(tmp, "on"), a.set, extra)
            n = sum(len(t["shapes"]) for t in on["targets"].values())
            t_off, t_on = off["timings"].get("review", 0), on["timings"].get("review", 0)
            print(f"{Path(shot).name:<28} {n:>6} {t_off:>10.2f} {t_on:>10.2f} "
                  f"{on['timings'].get('review_shapes', 0):>9.2f} {t_on - t_off:>8.2f} "
                  f"{c_on - c_off:>9.2f}")
        if a.char:
            out = os.path.join(tmp, "char")
            subprocess.run([sys.executable, "/work/shared/tools/char_case.py", FACEDT, a.char,
                            out], check=True, stdout=subprocess.DEVNULL)
            rep = json.loads(Path(out, "run", "report.json").read_text())
            n = sum(len(t["shapes"]) for t in rep["targets"].values())
            t = timings(os.path.join(out, "run"))
            print(f"{Path(a.char).name:<28} {n:>6} {'':>10} {t.get('review', 0):>10.2f} "
                  f"{t.get('review_shapes', 0):>9.2f} {'':>8} {'':>9}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
