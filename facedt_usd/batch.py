"""Console tool ``facedt-usd batch``: many shots from one JSON manifest on a local process pool.

    facedt-usd batch shots.json -o OUTROOT [--jobs N] [--force] [--summary-only]

The manifest (paths relative to the manifest's folder)::

    {"defaults": {"options": {"render.resolution": 512}},
     "shots": [
        {"name": "hero", "shot": "hero/shot.usda"},
        {"name": "villain", "shot": "villain.usda", "source": "/Chars/Src/Face",
         "targets": ["/Chars/Villain/Face"], "front": "-Y",
         "options": {"transfer.solver": "auto"}, "landmarks_json": "villain_ids.json",
         "strict": true}]}

Shot keys are those of ``facedt-usd process`` (:func:`facedt_usd.api.process`): ``name``
(required; the output folder ``OUTROOT/<name>`` and the farm layer name: letters, digits,
``_`` and ``-``), ``shot`` (required; the input stage), ``source``, ``targets`` (list of prim
paths), ``options`` (``{"stage.option": value}``, see :mod:`facedt_usd.config`), ``front``
(``"+Z"``, ``"-Y"``...), ``landmarks_json`` (file), ``seeds`` (``{"/prim/path": {"nose_tip":
1234, "eye_right": [x, y, z], ...}}``: two to five seed points per face that start the detector
on a face it refuses, as ``--seed``), ``strict`` (``true`` = ``--strict``; ``false`` leaves the
job prim's own setting). ``defaults`` holds the same keys but ``name`` and
``shot``; a shot's own keys win, its ``options`` are merged over the defaults' options.

The whole manifest is checked before anything runs; every problem is listed at once, each
naming its entry (``shots[2] 'villain'``), and the exit code is 2. Then every shot runs through
:func:`facedt_usd.api.process` in its own fresh worker process (``spawn``; ``--jobs`` workers at
once, default 1), so a crash or a leak of one shot cannot take the others with it, and the
worker's peak RSS is that shot's. One shot's failure does not stop the others.

Resumable: a shot whose verified outputs exist is skipped (status ``skipped``): its
``report.json`` says the run succeeded, every file it lists exists, it is of the same input file
with the same source, targets, seeds and options, and it is newer than the input stage and the
landmarks JSON. ``--force`` reruns every shot.

``OUTROOT/batch_summary.json`` (rewritten after every shot, key-sorted, shots in manifest order)::

    {"command": "batch", "exit_code": 11, "counts": {"failed": 1, "succeeded": 2, ...},
     "shots": [{"name", "shot", "status", "exit_code", "message", "outdir", "report",
                "seconds", "peak_rss_mb"}, ...], ...}

``status`` is ``succeeded``, ``skipped`` (verified outputs existed), ``failed``, ``pending``
(not run: the batch was interrupted) or ``missing`` (``--summary-only``: no usable report);
``outdir`` and ``report`` are relative to OUTROOT; ``exit_code`` is the shot's own (the table
of :mod:`facedt_usd.errors`). ``--summary-only`` runs nothing: it collects the shots' reports
into the summary (the farm's summary layer runs this).

Exit codes: 0 every shot succeeded or was skipped; 11 (:data:`EXIT_SOME_FAILED`) at least one
shot failed or (``--summary-only``) has no usable report, the summary says which and why;
2 bad command line or manifest; 130 interrupted (the running shots are stopped, the summary
says ``"interrupted": true`` and marks the unfinished shots ``pending``).
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import re
import resource
import shlex
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from facedt_usd.errors import FaceDTError, UsageError

log = logging.getLogger(__name__)

__all__ = ["Shot", "load_manifest", "run_batch", "collect_summary", "verified_outputs",
           "main", "EXIT_SOME_FAILED", "SUMMARY_NAME"]

EXIT_SOME_FAILED = 11
"""Exit code of a batch (or summary) in which at least one shot failed."""

SUMMARY_NAME = "batch_summary.json"

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
_OPTION_KEYS = ("source", "targets", "options", "front", "landmarks_json", "seeds", "strict")
_SHOT_KEYS = ("name", "shot", *_OPTION_KEYS)
_SUCCESS_STATUS = ("succeeded", "success", "ok", "complete", "completed")


@dataclass(frozen=True)
class Shot:
    """One validated manifest entry; paths are absolute.

    ``options`` is a tuple of ``(key, value)`` pairs (hashable, in manifest order); ``seeds``
    a tuple of ``(prim, ((name, id or (x, y, z)), ...))`` (see :func:`seeds_dict`)."""

    index: int
    name: str
    shot: str
    source: str | None = None
    targets: tuple | None = None
    options: tuple = ()
    front: str | None = None
    landmarks_json: str | None = None
    seeds: tuple = ()
    strict: bool = False

    @property
    def label(self) -> str:
        return f"shots[{self.index}] {self.name!r}"

    def outdir(self, outroot) -> Path:
        return Path(outroot) / self.name

    def api_kwargs(self) -> dict:
        """Keyword arguments of :func:`facedt_usd.api.process` (besides path and outdir)."""
        return {"source": self.source, "targets": list(self.targets) if self.targets else None,
                "options": dict(self.options), "front": self.front,
                "landmarks_json": self.landmarks_json, "seeds": self.seeds_dict() or None,
                "strict": True if self.strict else None}

    def seeds_dict(self) -> dict:
        """``{prim: {name: id or [x, y, z]}}`` of the shot's seeds ({} without)."""
        return {prim: {n: list(v) if isinstance(v, tuple) else v for n, v in pts}
                for prim, pts in self.seeds}

    def argv(self, outroot, executable: str = "facedt-usd") -> list[str]:
        """The equivalent ``facedt-usd process ...`` command line (a farm layer's command)."""
        cmd = [*shlex.split(executable), "process", self.shot,
               "-o", str(self.outdir(outroot).absolute())]
        if self.source:
            cmd += ["--source", self.source]
        for t in self.targets or ():
            cmd += ["--target", t]
        for key, value in self.options:
            cmd += ["--set", f"{key}={_option_text(value)}"]
        if self.front:
            cmd.append(f"--front={self.front}")  # "-Y" would read as an option
        if self.landmarks_json:
            cmd += ["--landmarks-json", self.landmarks_json]
        for prim, pts in self.seeds:
            for n, v in pts:
                text = ",".join(repr(float(c)) for c in v) if isinstance(v, tuple) else str(v)
                cmd += ["--seed", f"{prim}:{n}={text}"]
        if self.strict:
            cmd.append("--strict")
        return cmd


def _option_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return ",".join(repr(float(v)) for v in value)
    return str(value)


# ---------------------------------------------------------------------------------------------
# manifest


def load_manifest(path) -> list[Shot]:
    """Read and check a manifest; every problem is listed in one :class:`UsageError` (exit 2)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"cannot read the manifest ({exc.strerror}); give the path of a JSON "
                         'file {"shots": [...]}', prim=str(path)) from None
    except ValueError as exc:
        raise UsageError(f"the manifest is not valid JSON ({exc}); fix it and rerun",
                         prim=str(path)) from None
    problems: list[str] = []
    shots: list[Shot] = []
    if not isinstance(data, dict) or not isinstance(data.get("shots"), list):
        raise UsageError('the manifest must be a JSON object {"shots": [{"name": ..., '
                         '"shot": ...}, ...]}', prim=str(path))
    for key in sorted(set(data) - {"shots", "defaults"}):
        problems.append(f"unknown top-level key {key!r} (known: shots, defaults)")
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        problems.append('"defaults" must be an object of shot options')
        defaults = {}
    for key in ("name", "shot"):
        if key in defaults:
            problems.append(f'"defaults" cannot hold {key!r}: each shot names its own')
    if not data["shots"]:
        problems.append('"shots" is empty: list at least one shot')
    base = path.parent
    seen: dict[str, int] = {}
    for i, entry in enumerate(data["shots"]):
        shot, errs = _check_entry(i, entry, defaults, base)
        problems += errs
        if shot is None:
            continue
        key = shot.name.lower()
        if key in seen:
            problems.append(f"{shot.label}: name already used by shots[{seen[key]}] (names are "
                            "output folder names and must differ, ignoring case)")
        seen.setdefault(key, i)
        shots.append(shot)
    if problems:
        raise UsageError(f"{len(problems)} problem(s) in the manifest:\n  " + "\n  ".join(problems),
                         prim=str(path))
    return shots


def _check_entry(i: int, entry, defaults: dict, base: Path) -> tuple[Shot | None, list[str]]:
    """One manifest entry -> (Shot or None, problems)."""
    if not isinstance(entry, dict):
        return None, [f"shots[{i}]: must be an object with at least \"name\" and \"shot\""]
    name = entry.get("name")
    label = f"shots[{i}] {name!r}" if isinstance(name, str) else f"shots[{i}]"
    errs: list[str] = []
    for key in sorted(set(entry) - set(_SHOT_KEYS)):
        errs.append(f"{label}: unknown key {key!r} (known: {', '.join(_SHOT_KEYS)})")
    if not isinstance(name, str) or not _NAME.match(name):
        errs.append(f"{label}: \"name\" must be 1-64 letters, digits, '_' or '-' starting with a "
                    f"letter or digit (it names the output folder), got {name!r}")
    merged = {k: v for k, v in defaults.items() if k in _OPTION_KEYS}
    merged.update({k: v for k, v in entry.items() if k in _SHOT_KEYS})
    merged["options"] = {**(defaults.get("options") or {}
                            if isinstance(defaults.get("options"), dict) else {}),
                         **(entry.get("options") or {}
                            if isinstance(entry.get("options"), dict) else {})}
    if "options" in entry and not isinstance(entry["options"], dict):
        errs.append(f"{label}: \"options\" must be an object {{\"stage.option\": value}}")
    if "options" in defaults and not isinstance(defaults["options"], dict):
        errs.append("defaults: \"options\" must be an object {\"stage.option\": value}")
    shot_file = _check_file(label, "shot", merged.get("shot"), base, errs, required=True)
    lm_file = _check_file(label, "landmarks_json", merged.get("landmarks_json"), base, errs)
    source = merged.get("source")
    if source is not None and not _is_prim(source):
        errs.append(f"{label}: \"source\" must be an absolute prim path such as /World/Src/Face, "
                    f"got {source!r}")
    targets = merged.get("targets")
    if targets is not None and (not isinstance(targets, list) or not targets
                                or not all(_is_prim(t) for t in targets)):
        errs.append(f"{label}: \"targets\" must be a non-empty list of absolute prim paths, "
                    f"got {targets!r}")
    front = merged.get("front")
    if front is not None:
        from facedt_usd.frame import parse_direction
        try:
            if not isinstance(front, str):
                raise UsageError("it must be a string")
            parse_direction(front)
        except UsageError as exc:
            errs.append(f"{label}: \"front\" {front!r}: {exc}")
    seeds = _check_seeds(label, merged.get("seeds"), errs)
    strict = merged.get("strict", False)
    if not isinstance(strict, bool):
        errs.append(f"{label}: \"strict\" must be true or false, got {strict!r}")
    errs += _check_options(label, merged["options"])
    if errs:
        return None, errs
    return Shot(index=i, name=name, shot=shot_file, source=source,
                targets=tuple(targets) if targets else None,
                options=tuple(merged["options"].items()), front=front,
                landmarks_json=lm_file, seeds=seeds, strict=strict), []


def _check_seeds(label: str, value, errs: list) -> tuple:
    """The manifest's ``seeds`` as a hashable tuple (see :class:`Shot`); problems to ``errs``.
    The ``landmark-seeds`` rule judges them again against the face when the shot runs."""
    from facedt_usd.landmarks.seeds import SEED_NAMES

    if value is None:
        return ()
    how = ('{"/prim/path": {"nose_tip": 1234, "eye_right": [x, y, z], ...}} with two to five of '
           + ", ".join(SEED_NAMES))
    if not isinstance(value, dict) or not value:
        errs.append(f"{label}: \"seeds\" must be an object {how}, got {value!r}")
        return ()
    out = []
    for prim in sorted(value):
        pts = value[prim]
        if not _is_prim(prim):
            errs.append(f"{label}: \"seeds\": {prim!r} is not an absolute prim path")
            continue
        if not isinstance(pts, dict) or not 2 <= len(pts) <= len(SEED_NAMES):
            errs.append(f"{label}: \"seeds\" of {prim}: give {how}, got {pts!r}")
            continue
        row = []
        for name in sorted(pts):
            v = pts[name]
            if name not in SEED_NAMES:
                errs.append(f"{label}: \"seeds\" of {prim}: unknown seed {name!r} (known: "
                            + ", ".join(SEED_NAMES) + ")")
            elif isinstance(v, int) and not isinstance(v, bool) and v >= 0:
                row.append((name, v))
            elif (isinstance(v, list) and len(v) == 3 and all(
                    isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)):
                row.append((name, tuple(float(c) for c in v)))
            else:
                errs.append(f"{label}: \"seeds\" of {prim}: {name} must be a vertex id (int "
                            f">= 0) or a position [x, y, z] in the mesh's points, got {v!r}")
        out.append((prim, tuple(row)))
    return tuple(out)


def _is_prim(value) -> bool:
    return isinstance(value, str) and value.startswith("/") and len(value) > 1


def _check_file(label, key, value, base: Path, errs: list, required=False) -> str | None:
    if value is None:
        if required:
            errs.append(f"{label}: \"{key}\" is missing: give the input stage's path")
        return None
    if not isinstance(value, str) or not value:
        errs.append(f"{label}: \"{key}\" must be a file path, got {value!r}")
        return None
    p = Path(value).expanduser()
    p = p if p.is_absolute() else base / p
    if not p.is_file():
        errs.append(f"{label}: \"{key}\" {value!r}: no such file ({p}); paths are relative to "
                    "the manifest's folder")
        return None
    return str(p.absolute())


def _check_options(label: str, options: dict) -> list[str]:
    from facedt_usd.config import Config

    errs = []
    for key, value in options.items():
        if key == "strict":
            errs.append(f"{label}: give strict as the shot key \"strict\", not as an option")
        elif not isinstance(value, (str, int, float, bool)) and not (
                isinstance(value, list) and all(isinstance(v, (int, float)) for v in value)):
            errs.append(f"{label}: option {key!r} must be a string, number, boolean or list of "
                        f"numbers, got {value!r}")
    if errs:
        return errs
    try:
        Config.from_dict(options)
    except UsageError as exc:
        errs.append(f"{label}: {exc}")
    return errs


# ---------------------------------------------------------------------------------------------
# resumability


def _load_report(outdir: Path) -> dict | None:
    try:
        data = json.loads((outdir / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _listed_files(report: dict) -> list[str]:
    """Files a process report lists: output layers, contact sheet, review images."""
    out = [v for v in (report.get("outputs") or {}).values() if isinstance(v, str)]
    for face in (report.get("faces") or {}).values():
        if isinstance(face, dict):
            out += [face[k] for k in ("review_exr", "review_png") if isinstance(face.get(k), str)]
    return out


def _resolve(outdir: Path, p: str) -> Path:
    q = Path(p)
    return q if q.is_absolute() else outdir / q


def verified_outputs(shot: Shot, outroot) -> tuple[bool, str]:
    """(True, "") when ``shot``'s outputs in OUTROOT are complete, of the same input and
    options, and newer than the input; else (False, why not)."""
    from facedt_usd.config import Config

    outdir = shot.outdir(outroot)
    report = _load_report(outdir)
    if report is None:
        return False, "no readable report.json"
    status = report.get("status")
    if (report.get("command") != "process" or report.get("exit_code") != 0
            or report.get("error") or (status is not None and status not in _SUCCESS_STATUS)):
        return False, "report.json does not record a successful process run"
    files = _listed_files(report)
    if not {"wrapper", "delta"} <= set(report.get("outputs") or {}):
        return False, "report.json lists no output layers"
    missing = [f for f in files if not _resolve(outdir, f).is_file()]
    if missing:
        return False, f"listed output missing: {missing[0]}"
    inputs = report.get("inputs") or {}
    stage = inputs.get("stage")
    if not isinstance(stage, str) or (
            os.path.realpath(_resolve(outdir, stage)) != os.path.realpath(shot.shot)):
        return False, "report.json is of another input stage"
    if shot.source and inputs.get("source") != shot.source:
        return False, "report.json is of another source prim"
    if shot.targets and list(inputs.get("targets") or []) != list(shot.targets):
        return False, "report.json is of other target prims"
    if (inputs.get("seeds") or {}) != shot.seeds_dict():
        return False, "report.json is of other seeds"
    try:
        reported = Config.from_dict(report.get("config") or {})
        wanted = dict(shot.options, **({"strict": True} if shot.strict else {}))
        if Config.from_dict(wanted, base=reported) != reported:
            return False, "the options differ from the reported run's"
    except (UsageError, TypeError, ValueError):
        return False, "report.json's config is not this version's"
    made = (outdir / "report.json").stat().st_mtime
    for p in (shot.shot, shot.landmarks_json):
        if p and os.stat(p).st_mtime > made:
            return False, f"{os.path.basename(p)} changed after the reported run"
    return True, ""


# ---------------------------------------------------------------------------------------------
# the worker (runs in a spawned process)

_QUEUE = None
_STOP = None


def _init_worker(queue, stop, level: int) -> None:
    global _QUEUE, _STOP
    _QUEUE, _STOP = queue, stop
    queue.cancel_join_thread()  # exiting never waits on undelivered progress lines
    # an idle worker ignores Ctrl-C; run_shot takes it while a shot runs (see _run_round)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from facedt_usd.cli import log_to_stderr

    log_to_stderr(level)


class _QueueProgress:
    """api progress callback forwarding (shot, stage, done, total) to the parent's display."""

    def __init__(self, name: str):
        self.name = name
        self.last = (None, 0.0)

    def __call__(self, stage: str, done: int, total: int, message: str = "") -> None:
        now = time.monotonic()
        if _QUEUE is None or (stage == self.last[0] and now - self.last[1] < 0.25
                              and done < total):
            return
        self.last = (stage, now)
        try:
            _QUEUE.put_nowait((self.name, stage, int(done), int(total)))
        except Exception:  # a full or closed queue only loses a progress line
            pass


def run_shot(shot: Shot, outdir: str) -> dict:
    """Run one shot through :func:`facedt_usd.api.process`; never raises for a shot's failure.

    Returns ``{"status", "exit_code", "message", "seconds", "peak_rss_mb"}``."""
    from facedt_usd import api

    t0 = time.perf_counter()
    out = {"status": "succeeded", "exit_code": 0, "message": ""}
    prefix = f"[{shot.name}] "
    in_worker = _QUEUE is not None
    try:
        if in_worker:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            if _STOP.is_set():  # the batch was interrupted before this shot started
                raise KeyboardInterrupt
        report = api.process(shot.shot, outdir, progress=_QueueProgress(shot.name),
                             **shot.api_kwargs())
        out["exit_code"] = int(report.exit_code)
        if report.exit_code:
            out["status"] = "failed"
    except KeyboardInterrupt:
        if in_worker:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        out.update(status="pending", exit_code=130, message="interrupted")
    except FaceDTError as exc:
        out.update(status="failed", exit_code=exc.exit_code, message=str(exc))
    except Exception as exc:  # a bug: keep the traceback in the summary, go on with the others
        out.update(status="failed", exit_code=1, message=f"bug: {type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc())
        sys.stderr.write(prefix + traceback.format_exc())
    finally:
        if in_worker:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    out["seconds"] = round(time.perf_counter() - t0, 3)
    out["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    return out


# ---------------------------------------------------------------------------------------------
# the pool


@dataclass
class _Display:
    """Progress on stderr: one rewritten line on a terminal, a line per stage change else."""

    total: int
    stream: object = None
    enabled: bool = True
    done: int = 0
    failed: int = 0
    running: dict = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self):
        self.stream = self.stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def _write(self, text: str, keep: bool) -> None:
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r\x1b[K" + text[:150] + ("\n" if keep else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def stage(self, name, stage, done, total) -> None:
        with self.lock:
            old = self.running.get(name)
            self.running[name] = (stage, done, total)
            if self.tty:
                self._write(self._line(), keep=False)
            elif old is None or old[0] != stage:
                self._write(f"  {name}: {stage}", keep=True)

    def _line(self) -> str:
        now = " | ".join(f"{n}: {s} {d}/{t}" for n, (s, d, t) in self.running.items())
        return f"[{self.done}/{self.total} done, {self.failed} failed] {now}"

    def finished(self, name, row) -> None:
        with self.lock:
            self.running.pop(name, None)
            self.done += 1
            self.failed += row["status"] == "failed"
            text = (f"[{self.done:>{len(str(self.total))}}/{self.total}] {name} {row['status']}"
                    f" ({row.get('seconds') or 0:.1f} s)")
            if row["status"] == "failed":
                text += f" exit {row['exit_code']}: {row['message'].splitlines()[0][:200]}"
            self._write(text, keep=True)
            if self.tty and self.running:
                self._write(self._line(), keep=False)


def _row(shot: Shot, outroot: Path, **values) -> dict:
    row = {"name": shot.name, "shot": shot.shot, "outdir": shot.name,
           "report": f"{shot.name}/report.json", "status": "pending", "exit_code": None,
           "message": "", "seconds": None, "peak_rss_mb": None}
    row.update(values)
    return row


def _summary(shots, rows: dict, outroot: Path, manifest, command: str, jobs: int) -> dict:
    ordered = [rows[s.name] for s in shots]
    counts: dict[str, int] = {}
    for r in ordered:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    bad = any(r["status"] not in ("succeeded", "skipped") for r in ordered)
    return {"tool": "facedt-usd", "command": command, "manifest": str(manifest) if manifest
            else None, "outroot": str(outroot.absolute()), "jobs": jobs, "counts": counts,
            "exit_code": EXIT_SOME_FAILED if bad else 0, "shots": ordered}


def _write_summary(summary: dict, outroot: Path) -> Path:
    from facedt_usd.report import write_json_atomic

    path = outroot / SUMMARY_NAME
    write_json_atomic(str(path), summary)
    return path


_PRELOAD = ["facedt_usd.api", "facedt_usd.pipeline", "facedt_usd.usd.author",
            "facedt_usd.usd.check", "facedt_usd.review"]


def _context():
    """``forkserver`` (a server process that imports the pipeline once and forks a fresh
    single-threaded worker per shot) where the platform has it, else ``spawn``. Never plain
    ``fork``: the parent may hold threads and locks."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        return ctx
    return multiprocessing.get_context("spawn")


def _pool(jobs: int, queue, stop, level: int) -> ProcessPoolExecutor:
    # one shot per worker process: a crash, leak or cache of one shot never reaches the next,
    # and the worker's peak RSS is the shot's own
    kw = {"max_tasks_per_child": 1} if sys.version_info >= (3, 11) else {}
    return ProcessPoolExecutor(max_workers=jobs, mp_context=_context(),
                               initializer=_init_worker, initargs=(queue, stop, level), **kw)


def run_batch(shots: list[Shot], outroot, *, jobs: int = 1, force: bool = False,
              manifest=None, display: _Display | None = None, worker=run_shot,
              log_level: int = logging.WARNING) -> dict:
    """Run ``shots`` into ``outroot/<name>``; returns the summary (also written to
    ``outroot/batch_summary.json`` after every shot). ``worker(shot, outdir) -> row`` runs in a
    spawned process (default :func:`run_shot`). KeyboardInterrupt propagates after the summary
    is written with the unfinished shots ``pending``."""
    outroot = Path(outroot)
    display = display or _Display(total=len(shots), enabled=False)
    rows = {s.name: _row(s, outroot) for s in shots}
    todo = []
    for s in shots:
        ok, why = (False, "") if force else verified_outputs(s, outroot)
        if ok:
            rows[s.name] = _row(s, outroot, status="skipped", exit_code=0, seconds=0.0,
                                message="verified outputs exist")
            display.finished(s.name, rows[s.name])
        else:
            if why and why != "no readable report.json":
                log.info("%s: rerun (%s)", s.label, why)
            todo.append(s)
    _write_summary(_summary(shots, rows, outroot, manifest, "batch", jobs), outroot)
    queue = _context().Queue()
    interrupt = _context().Event()
    stop = threading.Event()
    reader = threading.Thread(target=_forward, args=(queue, display, stop), daemon=True)
    reader.start()
    interrupted = False
    try:
        pipes = (queue, interrupt, log_level)
        retry = _run_round(todo, outroot, jobs, pipes, worker, rows, display, shots, manifest)
        for s in retry:  # a worker died while others ran: rerun those shots one at a time
            _run_round([s], outroot, 1, pipes, worker, rows, display, shots, manifest,
                       last=True)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        # the parent never writes to the queue: a worker killed while writing may hold its lock
        stop.set()
        reader.join(timeout=5)
        queue.close()
        queue.cancel_join_thread()
        summary = _summary(shots, rows, outroot, manifest, "batch", jobs)
        if interrupted:
            summary.update(interrupted=True, exit_code=130)
        _write_summary(summary, outroot)
    return summary


def _forward(queue, display: _Display, stop: threading.Event) -> None:
    import queue as queue_mod

    while not stop.is_set():
        try:
            item = queue.get(timeout=0.2)
        except queue_mod.Empty:
            continue
        except (EOFError, OSError, ValueError):
            return
        display.stage(*item)


def _run_round(todo, outroot, jobs, pipes, worker, rows, display, shots, manifest,
               last=False) -> list[Shot]:
    """Run ``todo`` on a pool of ``jobs``; returns the shots lost to a dead worker (to retry),
    or, with ``last``, marks them failed."""
    if not todo:
        return []
    lost = []
    with _pool(min(jobs, len(todo)), *pipes) as pool:
        futures = {pool.submit(worker, s, str(s.outdir(outroot))): s for s in todo}
        pending = set(futures)
        try:
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in sorted(finished, key=lambda f: futures[f].index):
                    s = futures[fut]
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        if not last:
                            lost.append(s)
                            continue
                        result = {"status": "failed", "exit_code": 1, "seconds": None,
                                  "message": "the worker process died (killed by a signal or "
                                  "out of memory?); run this shot alone with facedt-usd process"}
                    rows[s.name] = _row(s, outroot, **result)
                    display.finished(s.name, rows[s.name])
                    _write_summary(_summary(shots, rows, outroot, manifest, "batch", jobs),
                                   outroot)
        except KeyboardInterrupt:
            # stop the running shots (a Ctrl-C on a terminal reached them already; a SIGINT
            # sent to this process alone did not), then wait for their workers to exit; shots
            # already handed to a worker see the event and do not start
            pipes[1].set()
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                try:
                    os.kill(proc.pid, signal.SIGINT)
                except OSError:
                    pass
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return sorted(lost, key=lambda s: s.index)


def _reported_seconds(outdir: Path, report: dict) -> float | None:
    """The run's total wall time: ``timings.json`` ``stages.total`` (or an older report's)."""
    try:
        stages = json.loads((outdir / "timings.json").read_text(encoding="utf-8"))["stages"]
    except (OSError, ValueError, KeyError, TypeError):
        stages = report.get("timings") or {}
    total = stages.get("total") if isinstance(stages, dict) else None
    return total if isinstance(total, (int, float)) else None


def collect_summary(shots: list[Shot], outroot, manifest=None) -> dict:
    """Summary from the shots' existing reports, running nothing (the farm's summary layer)."""
    outroot = Path(outroot)
    rows = {}
    for s in shots:
        ok, why = verified_outputs(s, outroot)
        report = _load_report(s.outdir(outroot)) or {}
        seconds = _reported_seconds(s.outdir(outroot), report)
        if ok:
            rows[s.name] = _row(s, outroot, status="succeeded", exit_code=0, seconds=seconds)
        elif report.get("error"):
            err = report["error"]
            msg = f"{err.get('prim')}: {err.get('message')}" if err.get("prim") else str(
                err.get("message"))
            rows[s.name] = _row(s, outroot, status="failed", seconds=seconds, message=msg,
                                exit_code=report.get("exit_code", err.get("exit_code")))
        else:
            rows[s.name] = _row(s, outroot, status="missing", message=why)
    summary = _summary(shots, rows, outroot, manifest, "batch-summary", 0)
    _write_summary(summary, outroot)
    return summary


# ---------------------------------------------------------------------------------------------
# console tool


def _parser(prog: str) -> argparse.ArgumentParser:
    from facedt_usd.cli import ArgumentParser

    p = ArgumentParser(prog=prog, description=(
        "Run every shot of a JSON manifest through facedt-usd process on a local process pool; "
        "resumable; writes OUTROOT/batch_summary.json."))
    p.add_argument("manifest", help='JSON file {"shots": [{"name": ..., "shot": ...}, ...]}')
    p.add_argument("-o", "--outroot", required=True,
                   help="output root: one folder per shot (OUTROOT/<name>) and the summary")
    p.add_argument("-j", "--jobs", type=int, default=1,
                   help="shots run at once, each in its own process (default 1; mind memory: "
                   "a 500k-vertex target needs GBs)")
    p.add_argument("--force", action="store_true",
                   help="rerun shots whose verified outputs exist")
    p.add_argument("--summary-only", action="store_true",
                   help="run nothing: collect the shots' reports into the summary")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    return p


def _print_table(summary: dict) -> None:
    rows = summary["shots"]
    w = max([len(r["name"]) for r in rows] + [4])
    print(f"{'shot':<{w}}  {'status':<9} {'exit':>4} {'seconds':>8}  message")
    for r in rows:
        sec = "" if r["seconds"] is None else f"{r['seconds']:.1f}"
        code = "" if r["exit_code"] is None else str(r["exit_code"])
        msg = (r["message"] or "").splitlines()[0][:120] if r["message"] else ""
        print(f"{r['name']:<{w}}  {r['status']:<9} {code:>4} {sec:>8}  {msg}")
    counts = ", ".join(f"{n} {k}" for k, n in sorted(summary["counts"].items()))
    print(f"{counts}; summary in {Path(summary['outroot']) / SUMMARY_NAME}")


def main(argv: list[str] | None = None, prog: str = "facedt-usd batch") -> int:
    """Run the console tool; returns the exit code."""
    from facedt_usd.cli import setup_logging

    args = None
    try:
        args = _parser(prog).parse_args(argv)
        setup_logging(args.verbose, args.quiet)
        if args.jobs < 1:
            raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
        manifest = Path(args.manifest).absolute()
        shots = load_manifest(manifest)
        outroot = Path(args.outroot).absolute()
        if outroot.exists() and not outroot.is_dir():
            raise UsageError("the output root is a file; choose a folder for -o", prim=str(outroot))
        try:
            outroot.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"cannot create the output root ({exc.strerror}); choose another -o",
                             prim=str(outroot)) from None
        if args.summary_only:
            summary = collect_summary(shots, outroot, manifest)
        else:
            display = _Display(total=len(shots), enabled=not args.quiet)
            level = logging.getLogger("facedt_usd").level
            summary = run_batch(shots, outroot, jobs=args.jobs, force=args.force,
                                manifest=manifest, display=display, log_level=level)
        if args.json:
            print(json.dumps(summary, indent=2, sort_keys=True))
        elif not args.quiet:
            _print_table(summary)
        return summary["exit_code"]
    except FaceDTError as exc:
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return exc.exit_code
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog}: interrupted; {SUMMARY_NAME} marks the shots not run "
                         "(pending); rerun the same command to resume\n")
        return 130


if __name__ == "__main__":
    sys.exit(main(prog="python -m facedt_usd.batch"))
