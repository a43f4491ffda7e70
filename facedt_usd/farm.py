"""Console tool ``facedt-usd farm``: a batch manifest as a render-farm job.

    facedt-usd farm shots.json -o OUTROOT --engine opencue [--spec-out job.xml] [--submit]

The job is built with OpenCue's own Python library, PyOutline (``pip install
'facedt-usd[farm]'``, package ``opencue-pyoutline``): one single-frame layer per shot, named
``shot_<name>``, whose command is exactly the ``facedt-usd process ...`` command line that
``facedt-usd batch`` runs for that shot (:meth:`facedt_usd.batch.Shot.argv`, absolute paths,
so OUTROOT and the inputs must be on storage the render nodes see), and a ``summary`` layer
that depends on every shot layer and runs ``facedt-usd batch MANIFEST -o OUTROOT
--summary-only`` (it writes ``OUTROOT/batch_summary.json``; exit 11 when a shot failed).

The spec is serialized with ``serialize_simple``: each layer's ``<cmd>`` is the command itself,
not PyOutline's ``pycuerun`` wrapper, so render nodes need facedt-usd only (not PyOutline) and
no outline session on shared storage. Without ``--spec-out`` or ``--submit`` the spec is printed
on stdout. ``--submit`` sends it to the Cuebot named by OpenCue's standard configuration
(``CUEBOT_HOSTS``, ``OPENCUE_CONFIG_FILE`` or ``~/.config/opencue/opencue.yaml``); when none
answers the tool stops with exit 12 (:class:`~facedt_usd.errors.SubmitError`).

A shot layer whose frame fails stays dead, and OpenCue holds the summary layer until every
layer it depends on has finished: retry or eat the dead frame (``--autoeat`` eats failed frames
automatically once the retries are spent) and the summary reports the failure. How the same
per-shot commands run under Deadline and Tractor: ``docs/farm.md``.
"""

from __future__ import annotations

import argparse
import getpass
import os
import re
import shlex
import shutil
import sys
import tempfile
from pathlib import Path

from facedt_usd.batch import Shot, load_manifest
from facedt_usd.errors import FaceDTError, SubmitError, UsageError

__all__ = ["summary_argv", "build_outline", "opencue_spec", "submit_opencue", "main"]

SUMMARY_LAYER = "summary"


def summary_argv(manifest, outroot, executable: str = "facedt-usd") -> list[str]:
    """The summary layer's command line (collects the shots' reports, runs nothing)."""
    return [*shlex.split(executable), "batch", str(Path(manifest).absolute()), "-o",
            str(Path(outroot).absolute()), "--summary-only"]


def _outline():
    try:
        import outline
        import outline.cuerun
        import outline.depend
        from outline.modules.shell import ShellCommand
    except ImportError as exc:
        raise UsageError(f"the OpenCue engine needs PyOutline ({exc}); install it with "
                         "pip install 'facedt-usd[farm]'") from None
    return outline, ShellCommand


def build_outline(shots: list[Shot], manifest, outroot, *, name: str, show: str | None = None,
                  shot: str | None = None, user: str | None = None,
                  executable: str = "facedt-usd", cores: float | None = None,
                  memory: str | None = None, service: str = "shell"):
    """The PyOutline ``Outline``: one ShellCommand layer per shot, a summary layer after them."""
    outline, ShellCommand = _outline()
    ol = outline.Outline(name, frame_range="1",
                         show=show or outline.config.get("outline", "default_show"),
                         shot=shot or outline.config.get("outline", "default_shot"),
                         user=user or getpass.getuser())
    args = {"service": service, "range": "1", "chunk": 1}
    if cores:
        args["cores"] = float(cores)
    if memory:
        args["memory"] = memory
    layers = []
    for s in shots:
        layer = ShellCommand(f"shot_{s.name}", command=shlex.join(s.argv(outroot, executable)),
                             type=outline.constants.LayerType.RENDER, **args)
        ol.add_layer(layer)
        layers.append(layer)
    summary = ShellCommand(SUMMARY_LAYER,
                           command=shlex.join(summary_argv(manifest, outroot, executable)),
                           type=outline.constants.LayerType.UTIL, service=service,
                           range="1", chunk=1)
    for layer in layers:
        summary.depend_on(layer, outline.depend.DependType.LayerOnLayer)
    ol.add_layer(summary)
    return ol


def _launcher(ol, pause: bool, autoeat: bool, maxretries: int | None):
    import outline.cuerun

    flags = {"pause": pause, "autoeat": autoeat, "nomail": True}
    if maxretries is not None:
        flags["maxretries"] = maxretries
    return outline.cuerun.OutlineLauncher(ol, **flags)


def _with_session_dir(fn):
    """Run ``fn()`` with PyOutline's session folder (written by ``Outline.setup``, unused by
    a serialize_simple spec) in a temporary folder that is removed afterwards."""
    import outline

    old = outline.config.get("outline", "session_dir", raw=True)
    tmp = tempfile.mkdtemp(prefix="facedt-opencue-")
    outline.config.set("outline", "session_dir", tmp)
    try:
        return fn()
    finally:
        outline.config.set("outline", "session_dir", old)
        shutil.rmtree(tmp, ignore_errors=True)


def opencue_spec(ol, *, pause: bool = False, autoeat: bool = False,
                 maxretries: int | None = None) -> str:
    """OpenCue job spec XML (a string) of an outline, commands as given."""
    launcher = _launcher(ol, pause, autoeat, maxretries)
    return _with_session_dir(lambda: launcher.serialize(use_pycuerun=False))


def submit_opencue(spec: str) -> list[str]:
    """Send a spec to the configured Cuebot; returns the launched job names."""
    try:
        import opencue
    except ImportError as exc:
        raise UsageError(f"--submit needs OpenCue's client ({exc}); install it with "
                         "pip install 'facedt-usd[farm]'") from None
    try:
        jobs = opencue.api.launchSpecAndWait(spec)
    except opencue.exception.CueException as exc:
        hosts = ", ".join(getattr(opencue.Cuebot, "Hosts", None) or []) or "none configured"
        raise SubmitError(
            f"the Cuebot did not take the job ({exc}); check CUEBOT_HOSTS or "
            f"OPENCUE_CONFIG_FILE (hosts tried: {hosts}), or write the spec with --spec-out "
            "and submit it later", prim="opencue") from None
    return [j.name() for j in jobs]


def _job_name(manifest: Path) -> str:
    stem = re.sub(r"[^A-Za-z0-9_]+", "_", manifest.stem).strip("_") or "batch"
    return f"facedt_{stem}"


def _parser(prog: str) -> argparse.ArgumentParser:
    from facedt_usd.cli import ArgumentParser

    p = ArgumentParser(prog=prog, description=(
        "Build a render-farm job from a batch manifest: one layer per shot running "
        "facedt-usd process, then a summary layer."))
    p.add_argument("manifest", help="the batch manifest (see facedt-usd batch --help)")
    p.add_argument("-o", "--outroot", required=True,
                   help="output root on storage the render nodes see (OUTROOT/<name> per shot)")
    p.add_argument("--engine", required=True, choices=["opencue"],
                   help="farm engine (Deadline and Tractor: see docs/farm.md)")
    p.add_argument("--spec-out", metavar="FILE", help="write the job spec XML to FILE")
    p.add_argument("--submit", action="store_true",
                   help="send the job to the Cuebot of OpenCue's configuration")
    p.add_argument("--name", help="job name (default: facedt_<manifest stem>)")
    p.add_argument("--show", help="OpenCue show (default: PyOutline's default_show)")
    p.add_argument("--shot", dest="cue_shot", help="OpenCue shot (default: default_shot)")
    p.add_argument("--user", help="job owner (default: the current user)")
    p.add_argument("--executable", default="facedt-usd",
                   help="how render nodes start the tool (default: facedt-usd on PATH), e.g. "
                   "'/opt/facedt/bin/facedt-usd' or 'rez env facedt -- facedt-usd'")
    p.add_argument("--service", default="shell", help="OpenCue service of every layer")
    p.add_argument("--cores", type=float, help="cores per shot layer (default: the service's)")
    p.add_argument("--memory", help="memory per shot layer, e.g. 8g (default: the service's)")
    p.add_argument("--maxretries", type=int, help="retries per frame (default: PyOutline's)")
    p.add_argument("--pause", action="store_true", help="launch the job paused")
    p.add_argument("--autoeat", action="store_true",
                   help="eat frames that fail after their retries so the summary still runs")
    return p


def main(argv: list[str] | None = None, prog: str = "facedt-usd farm") -> int:
    """Run the console tool; returns the exit code (0, 2 usage/manifest, 12 submission)."""
    try:
        args = _parser(prog).parse_args(argv)
        manifest = Path(args.manifest).absolute()
        shots = load_manifest(manifest)
        outroot = Path(args.outroot).absolute()
        if outroot.exists() and not outroot.is_dir():
            raise UsageError("the output root is a file; choose a folder for -o", prim=str(outroot))
        if not shlex.split(args.executable):
            raise UsageError("--executable is empty")
        ol = build_outline(shots, manifest, outroot, name=args.name or _job_name(manifest),
                           show=args.show, shot=args.cue_shot, user=args.user,
                           executable=args.executable, cores=args.cores, memory=args.memory,
                           service=args.service)
        spec = opencue_spec(ol, pause=args.pause, autoeat=args.autoeat,
                            maxretries=args.maxretries)
        if args.spec_out:
            _write_text(Path(args.spec_out), spec + "\n")
            print(f"wrote {args.spec_out}: {len(shots)} shot layer(s) and a summary layer")
        if args.submit:
            for name in submit_opencue(spec):
                print(f"submitted {name}")
        if not args.spec_out and not args.submit:
            print(spec)
        return 0
    except FaceDTError as exc:
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return exc.exit_code
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog}: interrupted\n")
        return 130


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UsageError(f"cannot write the spec ({exc.strerror}); choose another --spec-out",
                         prim=str(path)) from None


if __name__ == "__main__":
    sys.exit(main(prog="python -m facedt_usd.farm"))
