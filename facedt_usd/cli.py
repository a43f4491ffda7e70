"""Console script ``facedt-usd``: a thin argparse layer over :mod:`facedt_usd.api`.

    facedt-usd process shot.usda [-o OUTDIR] [--source PRIM] [--target PRIM ...]
                      [--seed PRIM:NAME=VALUE ...] [--landmarks-json FILE]
    facedt-usd landmarks shot.usda [-o OUTDIR] ...
    facedt-usd validate shot.usda
    facedt-usd detectors
    facedt-usd batch MANIFEST -o OUTROOT [--jobs N]      (facedt_usd.batch)
    facedt-usd farm MANIFEST -o OUTROOT --engine opencue (facedt_usd.farm)

Exit codes are those of :mod:`facedt_usd.errors` (0 success, 2 usage, 3 input, 4 job, 5 mesh,
6 landmarks, 7 correspondence, 8 transfer, 9 authoring, 10 strict, 1 a bug, 130 SIGINT,
143 SIGTERM).

``--json`` prints the report document (the one written to ``report.json``, see
:mod:`facedt_usd.report`) on stdout, on success and on failure alike; an error found before the
run starts (a bad flag) gives the same document with ``status: "failed"`` and empty sections.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path

from facedt_usd import __version__
from facedt_usd.errors import FaceDTError, UsageError

log = logging.getLogger("facedt_usd.cli")


class ArgumentParser(argparse.ArgumentParser):
    """argparse that raises UsageError (exit 2, one line) instead of exiting; shared by every
    console tool."""

    def error(self, message):  # exit code 2 like UsageError, one line, no traceback
        self.print_usage(sys.stderr)
        raise UsageError(message)


def _parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="facedt-usd", description=(
        "Transfer facial blend shapes from a source character to target faces of any topology, "
        "fully automatically."))
    p.add_argument("--version", action="version", version=f"facedt-usd {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=ArgumentParser)

    def common(sp, outdir=True):
        sp.add_argument("stage", help="input stage (.usda, .usdc, .usdz); never modified")
        if outdir:
            sp.add_argument("-o", "--outdir", help="output folder (default: ./<stem>.facedt)")
        sp.add_argument("--source", help="source mesh prim (overrides the FaceDTJob prim)")
        sp.add_argument("--target", action="append", dest="targets", metavar="PRIM",
                        help="target mesh prim; repeat for several (overrides the job prim)")
        sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        dest="options", help="config override, e.g. render.resolution=768")
        sp.add_argument("--strict", action="store_true", default=None,
                        help="turn warnings into errors (exit code 10)")
        sp.add_argument("--json", action="store_true", help="print the report as JSON")
        sp.add_argument("--seed", action="append", default=[], metavar="PRIM:NAME=VALUE",
                        dest="seeds", help="a seed point that starts the detector on a face it "
                        "refuses or gets wrong: NAME one of eye_right, eye_left, nose_tip, "
                        "mouth_right, mouth_left (the subject's right/left); VALUE a vertex id "
                        "or x,y,z in the mesh's local space; repeat, two to five per face, e.g. "
                        "--seed /Shot/Target/Head:nose_tip=1234")
        sp.add_argument("-v", "--verbose", action="count", default=0)
        sp.add_argument("-q", "--quiet", action="store_true")

    for name, text in (("process", "run the whole transfer"),
                       ("landmarks", "only detect landmarks: review images and primvars")):
        sp = sub.add_parser(name, help=text)
        common(sp)
        sp.add_argument("--front", help="world direction the faces look towards (+Z, -Y, ...)")
        sp.add_argument("--landmarks-json", metavar="FILE",
                        help='{"/prim/path": [68 vertex ids]} used instead of detection, or '
                        '{"/prim/path": {"seeds": {"nose_tip": 1234, ...}}} to start it')
    sp = sub.add_parser("validate", help="run every input check process runs before its solve "
                        "and list every problem at once; writes nothing")
    common(sp, outdir=False)
    sp.add_argument("--landmarks-json", metavar="FILE",
                    help="check this landmarks JSON as process would use it")
    sp.add_argument("--list-rules", action="store_true",
                    help="print the checks (name and one-line description) in run order")
    sub.add_parser("detectors", help="list the available landmark detectors")
    # delegated to their own console tools (facedt_usd.batch / facedt_usd.farm main())
    sub.add_parser("batch", help="run a JSON manifest of shots on a local process pool",
                   add_help=False)
    sub.add_parser("farm", help="write (or submit) a manifest as a render-farm job", add_help=False)
    return p


def _seeds(items: list[str]) -> dict | None:
    """{prim: {name: vertex id or [x, y, z]}} from ``--seed PRIM:NAME=VALUE`` flags (the
    ``landmark-seeds`` rule judges names and values); None without flags."""
    out: dict = {}
    for item in items:
        left, sep, value = item.partition("=")
        prim, colon, name = left.rpartition(":")
        if not sep or not colon or not prim or not name or not value.strip():
            raise UsageError(f"--seed expects PRIM:NAME=VALUE (e.g. /Shot/Target/Head:"
                             f"nose_tip=1234 or ...:eye_right=3.1,160.2,9.8), got {item!r}")
        value = value.strip()
        parsed: object = value
        try:
            parsed = ([float(v) for v in value.split(",")] if "," in value else int(value))
        except ValueError:
            pass  # the rule names the prim and says what a value must be
        out.setdefault(prim.strip(), {})[name.strip()] = parsed
    return out or None


def _options(pairs: list[str]) -> dict:
    out = {}
    for item in pairs:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--set expects KEY=VALUE, got {item!r}")
        out[key.strip()] = value.strip()
    return out


class _ProgressPrinter:
    """Progress lines on stderr for the long stages (per face, per shape)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.last = 0.0
        self.tty = sys.stderr.isatty()

    def __call__(self, stage: str, done: int, total: int, message: str = ""):
        if not self.enabled:
            return
        now = time.monotonic()
        final = done >= total
        if not final and now - self.last < 0.2 and done:
            return
        self.last = now
        text = f"{stage:>15} {done}/{total} {message}"[:100]
        if self.tty:
            sys.stderr.write("\r" + text.ljust(100) + ("\n" if final else ""))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()


def setup_logging(verbose: int, quiet: bool) -> None:
    """The console tools' logging from their ``-v``/``-q`` flags."""
    log_to_stderr(logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO
                                                 if verbose else logging.WARNING))


def log_to_stderr(level: int) -> None:
    """The package's records at ``level`` and above go to stderr, one line each."""
    root = logging.getLogger("facedt_usd")
    root.handlers[:] = []
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root.addHandler(h)
    root.setLevel(level)
    root.propagate = False


def _print_json(report) -> None:
    print(json.dumps(report.to_dict(), indent=2, sort_keys=True))


def _failure_report(exc, args, argv):
    """The report of a run that failed: the one the API wrote, or (an error before the run) a
    report of the same shape."""
    report = getattr(exc, "report", None)
    if report is None:
        from facedt_usd.report import Report

        command = getattr(args, "command", None) or next(
            (a for a in (argv or sys.argv[1:]) if a in ("process", "landmarks", "validate")),
            "process")
        report = Report(command=command, status="failed", exit_code=exc.exit_code,
                        error=exc.to_dict())
    return report


def _wants_json(args, argv) -> bool:
    if args is not None:
        return bool(getattr(args, "json", False))
    return "--json" in (argv if argv is not None else sys.argv[1:])


class _Terminated(KeyboardInterrupt):
    """SIGTERM (a farm killing the job): handled like SIGINT, exit code 143."""

    exit_code = 143


def _on_sigterm(signum, frame):
    raise _Terminated()


def _summary(report, args) -> None:
    if args.json:
        _print_json(report)
        return
    if args.quiet:
        return
    for f in report.findings:
        print(str(f))
    out = report.outputs
    if "wrapper" in out:
        print(f"wrote {Path(args.outdir) / out['wrapper']}")
    if report.command != "validate":
        page = out.get("review_page") or out.get("contact_sheet")
        review = f"review in {Path(args.outdir) / page}; " if page else ""
        print(f"{review}report in {Path(args.outdir) / 'report.json'}")
    else:
        for prim, info in report.faces.items():
            own = info.get("existing_shapes") or []
            shapes = (f"{len(own)} blend shapes of its own" if own and not info["blend_shapes"]
                      else f"{len(info['blend_shapes'])} blend shapes")
            print(f"{prim}: {info['points']} points, {info['triangles']} triangles, {shapes}")


def _list_rules() -> None:
    from facedt_usd.checks.job import JOB_RULES
    from facedt_usd.checks.mesh import MESH_RULES
    from facedt_usd.usd.rules import STAGE_RULES

    for kind, rules in (("stage", STAGE_RULES), ("mesh", MESH_RULES), ("job", JOB_RULES)):
        for name, text in rules.describe():
            print(f"{kind:<6} {name:<26} {text}")


def _validate_failed(exc: FaceDTError, args) -> None:
    """validate without --json: every finding of a refused shot on stdout."""
    report = getattr(exc, "report", None)
    if report is not None and not args.quiet:
        for f in report.findings:
            print(str(f))


def main(argv: list[str] | None = None) -> int:
    """Run the console script; returns the exit code.

    Before numpy loads, the script turns off numpy's transparent-huge-page advice for large
    arrays (``NUMPY_MADVISE_HUGEPAGE=0`` unless the environment sets it): the kernel zeroes and
    compacts 2 MB pages on the first touch of every new large array, 14.6 s of system time in
    a 548k-vertex run against 5.3 s without (52 CPU s in all against 60, the same bytes,
    docs/performance.md §5). ``batch`` and ``farm`` workers inherit it.
    """
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
    from facedt_usd import api

    args = None
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("batch", "farm"):  # own console tools with their own options
        import importlib
        return importlib.import_module(f"facedt_usd.{argv[0]}").main(
            argv[1:], prog=f"facedt-usd {argv[0]}")
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (main() called from a thread)
        pass
    try:
        args = _parser().parse_args(argv)
        if not args.command:
            _parser().print_help(sys.stderr)
            return 2
        if args.command == "detectors":
            from facedt_usd.landmarks.detector import available_detectors
            for name in available_detectors():
                print(name)
            return 0
        setup_logging(args.verbose, args.quiet)
        options = _options(args.options)
        if args.command == "validate" and args.list_rules:
            _list_rules()
            return 0
        if args.command == "validate":
            report = api.validate(args.stage, source=args.source, targets=args.targets,
                                  options=options, strict=args.strict,
                                  landmarks_json=args.landmarks_json, seeds=_seeds(args.seeds))
        else:
            if not args.outdir:
                args.outdir = str(Path.cwd() / (Path(args.stage).stem + ".facedt"))
            fn = api.process if args.command == "process" else api.landmarks
            report = fn(args.stage, args.outdir, source=args.source, targets=args.targets,
                        options=options, front=args.front,
                        landmarks_json=args.landmarks_json, seeds=_seeds(args.seeds),
                        strict=args.strict,
                        progress=_ProgressPrinter(not args.quiet and not args.json))
        _summary(report, args)
        return report.exit_code
    except FaceDTError as exc:
        sys.stderr.write(f"facedt-usd: error: {exc}\n")
        if _wants_json(args, argv):
            _print_json(_failure_report(exc, args, argv))
        elif args is not None and getattr(args, "command", None) == "validate":
            _validate_failed(exc, args)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        code = 143 if isinstance(exc, _Terminated) else 130
        sys.stderr.write(f"facedt-usd: {'terminated' if code == 143 else 'interrupted'}\n")
        report = getattr(exc, "report", None)
        if report is not None and _wants_json(args, argv):
            _print_json(report)
        return code
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)

