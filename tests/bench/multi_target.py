"""Benchmark: one source onto several targets in one run, before/after side by side (issue 15).

    python tests/bench/multi_target.py [--before PATH] [--targets 3] [--repeat 1]

The shot: the demo's source face (``examples/demo/source_head.usdc``) and ``--targets`` copies of
the demo's target head (``target_head.usdc``), each under its own prim at its own place, all
named by one FaceDTJob; default settings (review images included). Every (code tree, run) is
``facedt_usd.api.process`` in its own child process; the table gives the child's CPU seconds
(user + system, ``os.wait4``), wall seconds and peak RSS, the run's stage timings
(``timings.json``), and per target the transfer's own figures from ``report.json``. The source's
work that the run does once (its landmarks, the detector) shows in ``landmarks``; the per-target
rows show what each target costs. ``--before PATH`` is another checkout of the product
(``git archive <commit> | tar -x -C PATH``); its outputs are compared with this checkout's
(``tests/bench/compare_outputs.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "examples" / "demo"

_TARGET = '''    def "Target{k}" (
        prepend references = @{target}@
    )
    {{
        double3 xformOp:translate = ({x}, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
'''


def build_shot(folder: Path, n: int) -> Path:
    """The demo shot with ``n`` target heads; returns its path."""
    text = (DEMO / "shot.usda").read_text()
    text = text.replace("@./source_head.usdc@", f"@{DEMO / 'source_head.usdc'}@")
    start = text.index('    def "Target" (')
    end = text.index("    def FaceDTJob")
    targets = "".join(_TARGET.format(k=k, target=DEMO / "target_head.usdc", x=0.2 + 0.4 * k)
                      for k in range(n))
    text = text[:start] + targets + text[end:]
    rel = ", ".join(f"</Shot/Target{k}/Head>" for k in range(n))
    text = text.replace("rel facedt:targets = </Shot/Target/Head>",
                        f"rel facedt:targets = [{rel}]")
    path = folder / "shot.usda"
    path.write_text(text)
    return path


def _child(root: Path, shot: Path, out: Path) -> dict:
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import facedt_usd; "
            "assert facedt_usd.__file__.startswith(sys.argv[1]), facedt_usd.__file__; "
            "from facedt_usd import api; api.process(sys.argv[2], sys.argv[3])")
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", code, str(root.resolve()), str(shot),
                             str(out)])
    _, status, usage = os.wait4(proc.pid, 0)
    row = {"wall": time.perf_counter() - t0, "cpu": usage.ru_utime + usage.ru_stime,
           "rss_mb": usage.ru_maxrss / 1024, "exit": os.waitstatus_to_exitcode(status)}
    try:
        row["stages"] = json.loads((out / "timings.json").read_text())["stages"]
        row["targets"] = json.loads((out / "timings.json").read_text()).get("targets", {})
    except (OSError, ValueError, KeyError):
        row["stages"], row["targets"] = {}, {}
    return row


def main(argv=None) -> int:
    sys.path.insert(0, str(ROOT))
    from tests.bench.speed import uptime

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", help="another checkout of the product for the 'before' column")
    ap.add_argument("--targets", type=int, default=3)
    ap.add_argument("--keep", help="keep the shot and outputs in this folder")
    args = ap.parse_args(argv)
    trees = [("after", ROOT)] + ([("before", Path(args.before))] if args.before else [])
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.keep or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        shot = build_shot(folder, args.targets)
        print(f"load before: {uptime()}")
        rows = {}
        for label, root in trees:
            rows[label] = _child(root, shot, folder / f"out_{label}")
            print(f"{label}: exit {rows[label]['exit']}, {rows[label]['cpu']:.1f} CPU s, "
                  f"{rows[label]['wall']:.1f} s wall, peak {rows[label]['rss_mb']:.0f} MB; "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)
        print(f"\n### demo source onto {args.targets} demo targets, one run\n")
        print("| | " + " | ".join(lbl for lbl, _ in trees) + " |")
        print("|---|" + "---|" * len(trees))
        for key, fmt in (("cpu", "{:.1f}"), ("wall", "{:.1f}"), ("rss_mb", "{:.0f}")):
            print(f"| {key} | " + " | ".join(fmt.format(rows[lbl][key]) for lbl, _ in trees)
                  + " |")
        stages = sorted({k for r in rows.values() for k in r["stages"]})
        for k in stages:
            print(f"| {k} (wall) | " + " | ".join(
                f"{rows[lbl]['stages'].get(k, float('nan')):.2f}" for lbl, _ in trees) + " |")
        if args.before:
            cmp = subprocess.run([sys.executable, str(ROOT / "tests" / "bench" /
                                                      "compare_outputs.py"),
                                  str(folder / "out_before"), str(folder / "out_after")],
                                 capture_output=True, text=True)
            print("\ncompare_outputs before after: " + " / ".join(
                cmp.stdout.strip().splitlines()[-2:]))
        print(f"\nload after: {uptime()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
