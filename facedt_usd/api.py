"""The one entry point for the CLI and publish hooks.

    from facedt_usd import api
    report = api.process("shot.usda", "out/shot")        # raises FaceDTError subclasses
    print(report.status, report.outputs["wrapper"])      # "ok", "shot.facedt.usda"

:func:`process` reads the job from the stage, lands 68 landmarks on every face, builds the
source→target correspondence, transfers every shape (one factorization per target, one solve per
shape), authors the result non-destructively, checks it with Pixar's UsdSkel, writes review images
and ``report.json``. :func:`landmarks` stops after the landmarks (review images + primvars) so a
TD can check a face before a full run. :func:`validate` only reads and checks the job.

The input is a file path or a ``Usd.Stage`` (see :mod:`facedt_usd.usd.inputs` for when a stage is
flattened into the output folder). Outputs are written to a staging folder, verified and renamed
into place as the last step (:mod:`facedt_usd.outputs`): a run that stops for any reason leaves
nothing at the final names and a ``report.json`` whose ``status`` says how it ended.

Progress: ``progress(stage, done, total, message)`` is called as the run advances, ``done``
going from 0 to ``total`` within each stage. Stages, in order: ``read`` (0/1, 1/1),
``landmarks`` (per face), ``transfer`` (per target; inside one target ``correspondence`` per
closest-point step, then ``transfer`` again per batch of shapes), ``author``, ``verify``,
``review`` (per face; not when ``output.review`` is off), ``commit`` (0/1, just before the
renames). ``message`` is the prim (or file) concerned, or "". The callback may raise: the run
stops, writes its report (``failed``, or ``interrupted`` for KeyboardInterrupt) and the exception
propagates unchanged.

Cancel: ``cancel`` is a ``threading.Event`` or any callable returning true to stop; it is
checked at every progress call (between stages, faces, targets and shape batches), so also just
before the commit. A cancelled run raises :class:`~facedt_usd.errors.CancelledError` (exit code
13) after writing a report with ``status: "cancelled"`` and no outputs.

Every deliberate failure is a :class:`~facedt_usd.errors.FaceDTError` with an exit code; the report
is written (with the error) before it propagates, so a hook always finds ``report.json``; the
exception carries the Report as ``exc.report``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from contextlib import ExitStack, nullcontext
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

import facedt_usd.usd  # noqa: F401  (registers the USD schema before any stage is opened)
from facedt_usd import __version__
from facedt_usd.checks import Problem, raise_for
from facedt_usd.checks.job import JOB_RULES, RunInputs, face_seeds
from facedt_usd.config import Config
from facedt_usd.errors import (
    AuthoringError,
    CancelledError,
    FaceDTError,
    JobError,
    StrictError,
    UsageError,
)
from facedt_usd.frame import parse_direction
from facedt_usd.job import Job
from facedt_usd.mesh import FaceMesh
from facedt_usd.outputs import REPORT, REVIEW, TIMINGS, OutputFolder
from facedt_usd.parts import split_ids, split_result
from facedt_usd.pipeline import PreparedFace, Progress, RunContext, prepare_faces, transfer_target
from facedt_usd.report import Report
from facedt_usd.usd.author import file_sha256
from facedt_usd.weld import unweld_ids, unweld_result, weld_face, weld_ids

log = logging.getLogger(__name__)

__all__ = ["process", "landmarks", "validate", "Progress"]


def _noop(stage: str, done: int, total: int, message: str = "") -> None:
    pass


def _config(job: Job, options: dict | None, strict: bool | None) -> Config:
    try:
        cfg = Config.from_dict(job.options)
    except UsageError as exc:
        raise UsageError(f"facedt:options: {exc.detail}; fix the job prim's options",
                         prim=job.job_prim) from None
    cfg = Config.from_dict(options or {}, base=cfg)
    if strict is not None:
        cfg = Config.from_dict({"strict": strict}, base=cfg)
    return cfg


def _read_landmarks_json(path: str | None) -> dict:
    """{prim path: raw entry} from a JSON file ``{"/Prim/Path": [68 ids, -1 unused]}`` or
    ``{"/Prim/Path": {"seeds": {...}}}``; split by :func:`_overrides`, the values are judged by
    the ``landmark-overrides`` and ``landmark-seeds`` rules."""
    if not path:
        return {}
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except OSError as exc:
        raise UsageError(f"cannot read the landmarks JSON ({exc.strerror}): check the path "
                         "given to --landmarks-json", prim=str(path)) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise UsageError(f"the landmarks JSON cannot be decoded ({exc}): write it as UTF-8 JSON "
                         '{"/prim/path": [68 vertex ids, -1 unused]}', prim=str(path)) from None
    if not isinstance(data, dict):
        raise UsageError("the landmarks JSON must map prim paths to lists of 68 vertex ids "
                         '({"/prim/path": [68 ids, -1 unused]}) or to seeds '
                         '({"/prim/path": {"seeds": {"nose_tip": 1234, ...}}})', prim=str(path))
    return {str(k): v for k, v in data.items()}


def _write_reviews(faces: list[PreparedFace], ctx: RunContext, out: OutputFolder,
                   results=()) -> None:
    from facedt_usd.review import write_run_review

    mm = 1000.0 * float(ctx.report.inputs.get("meters_per_unit") or 1.0)
    write_run_review(Path(out.staged(REVIEW)), faces, list(results), ctx.report, ctx.config, mm,
                     metadata={"facedt:version": __version__}, progress=ctx.step)
    _relative_paths(ctx.report, out)


def _write_failure_review(exc: BaseException, report: Report, out: OutputFolder) -> bool:
    """The refused face's image and page (a LandmarkError that carries its best view), staged
    in a fresh ``review/``; True when written (the only review a stopped run keeps)."""
    if getattr(exc, "review", None) is None or not report.config.get("output", {}).get(
            "review", True):
        return False
    from facedt_usd.review import write_failure_review

    folder = Path(out.staged(REVIEW))
    shutil.rmtree(folder, ignore_errors=True)  # nothing of a review stage cut short
    try:
        written = write_failure_review(folder, exc, report,
                                       report.config.get("landmarks", {}).get("min_confidence"))
    except (OSError, FaceDTError) as err:
        log.warning("could not write the failure review: %s", err)
        return False
    _relative_paths(report, out)
    return bool(written)


def _relative_paths(report: Report, out: OutputFolder) -> None:
    """Every absolute path under the output (or staging) folder in the report's outputs, faces
    and targets sections, made relative to the output folder."""
    roots = [r for r in (out.staging, out.root) if r]

    def fix(value):
        if isinstance(value, dict):
            return {k: fix(v) for k, v in value.items()}
        if isinstance(value, list):
            return [fix(v) for v in value]
        if isinstance(value, str) and os.path.isabs(value) and any(
                value == r or value.startswith(r + os.sep) for r in roots):
            return out.relative(value)
        return value

    report.outputs = fix(report.outputs)
    report.faces = fix(report.faces)
    report.targets = fix(report.targets)


def _provenance(path: str, cfg: Config, job: Job) -> dict:
    return {
        "tool": "facedt-usd",
        "version": __version__,
        "input": os.path.basename(path),
        "input_sha256": file_sha256(path),
        "config": cfg.to_dict(),
        "source": job.source.prim_path,
        "targets": [t.prim_path for t in job.targets],
    }


class _Tracker:
    """The run's progress relay (``RunContext.progress``) and cancel check
    (``RunContext.cancel``): remembers the current stage and marks an exception raised by the
    caller's callbacks, so the report can say so."""

    def __init__(self, callback: Progress | None, cancel):
        self.callback = callback or _noop
        self.cancel = cancel
        self.stage = "read"
        self.callback_error: BaseException | None = None

    def check(self) -> None:
        c = self.cancel
        if c is None:
            return
        try:
            stop = c.is_set() if hasattr(c, "is_set") else c()
        except BaseException as exc:
            self.callback_error = exc
            raise
        if stop:
            raise CancelledError(f"cancelled by the caller during {self.stage}; nothing was "
                                 "written at the final names", stage=self.stage)

    def __call__(self, stage: str, done: int, total: int, message: str = "") -> None:
        self.stage = stage
        try:
            self.callback(stage, done, total, message)
        except BaseException as exc:
            self.callback_error = exc
            raise

    def step(self, stage: str, done: int, total: int, message: str = "") -> None:
        """What RunContext.step does: progress, then the cancel check."""
        self(stage, done, total, message)
        self.check()


def _ended(report: Report, exc: BaseException, track: _Tracker) -> None:
    """Record in ``report`` how a run that did not complete ended."""
    report.outputs = {}
    if isinstance(exc, FaceDTError):
        report.error = exc.to_dict()
        report.exit_code = exc.exit_code
        report.status = "cancelled" if isinstance(exc, CancelledError) else "failed"
        return
    name = type(exc).__name__
    by_callback = exc is track.callback_error
    if not isinstance(exc, Exception):  # KeyboardInterrupt, SystemExit
        # 130: SIGINT; the CLI's SIGTERM interrupt carries 143
        report.status, report.exit_code = "interrupted", int(getattr(exc, "exit_code", 130))
        message = f"interrupted ({name}{' from a callback' if by_callback else ''})"
    else:
        report.status, report.exit_code = "failed", 1
        message = (f"the progress or cancel callback raised {name}: {exc}" if by_callback else
                   f"unexpected {name}: {exc} (a bug: please report it with the traceback)")
    report.error = {"error": name, "exit_code": report.exit_code, "stage": track.stage,
                    "prim": None,
                    "message": f"{message} during {track.stage}; nothing was written at the "
                               "final names"}


def _output_names(out: OutputFolder) -> dict:
    """{role: (path, "file"/"folder")} the run writes in the output folder (output rule)."""
    roles = dict(zip(("wrapper", "delta", "input"), out.names))
    names = {role: (out.final(n), "file") for role, n in roles.items()}
    names.update(report=(out.final(REPORT), "file"), timings=(out.final(TIMINGS), "file"),
                 review=(out.final(REVIEW), "folder"))
    return names


def _input_file(ref, out: OutputFolder | None, scratch: list) -> str:
    """The file to read: the input path, or the stage flattened (into the staging folder; for
    ``validate`` into a scratch folder that is removed)."""
    from facedt_usd.usd.inputs import flatten_input

    if not ref.flatten:
        return ref.path
    if out is not None:
        _make_folder(out)
        return flatten_input(ref, out.staged(ref.flattened_name))
    scratch.append(tempfile.TemporaryDirectory(prefix="facedt-validate-"))
    return flatten_input(ref, os.path.join(scratch[-1].name, ref.flattened_name))


def _onto_faces(job: Job, overrides: dict, seeds: dict | None, seeds_origin: dict | None,
                report: Report) -> None:
    """Landmark ids and seeds given for one *part* of a face made of several meshes (its own
    vertex ids, or positions in its own point space: what a TD reads off that mesh) moved, in
    place, onto the face: ids shifted by the part's first vertex in the face, positions taken
    through the part's transform into the face's space. A face's own entry wins where both
    name the same seed; ids given for several parts of one face are combined (an id given on
    two parts is the ``landmark-overrides`` rule's to refuse)."""
    parts = {p[0]: (face, p) for face in (job.source, *job.targets) for p in face.parts
             if p[0] != face.prim_path}
    for key in [k for k in list(overrides) if k in parts]:
        face, (_, start, count, _m) = parts[key]
        ids = overrides.pop(key)
        try:
            local = [int(i) for i in ids]
        except (TypeError, ValueError):
            overrides[key] = ids  # not ids: the rule says so, naming the part
            continue
        bad = [i for i in local if i >= count]
        if bad:
            raise JobError(f"landmark ids {bad[:5]} are not vertices of this mesh (it has "
                           f"{count} points); give ids of this mesh (-1 = unused)", prim=key)
        moved = [i + start if i >= 0 else -1 for i in local]
        base = overrides.get(face.prim_path)
        if isinstance(base, list) and len(base) == len(moved):
            moved = [b if int(b) >= 0 else m for b, m in zip(base, moved)]
        overrides[face.prim_path] = moved
        report.add("info", key, f"its landmark ids are read as ids of the face "
                   f"{face.prim_path} (+{start})", "landmark-overrides")
    if not seeds:
        return
    for key in [k for k in list(seeds) if k in parts]:
        face, (_, start, count, m) = parts[key]
        given = seeds.pop(key)
        origin = (seeds_origin or {}).pop(key, "seeds")
        if not isinstance(given, dict):
            seeds[key] = given  # the rule refuses it, naming the part
            continue
        moved = {}
        for name, v in given.items():
            if isinstance(v, (list, tuple)) and len(v) == 3:
                q = np.append(np.asarray(v, dtype=np.float64), 1.0) @ np.asarray(m, np.float64)
                moved[name] = q[:3].tolist()
            elif isinstance(v, (int, np.integer)) and not isinstance(v, bool):
                if not 0 <= int(v) < count:
                    raise JobError(f"seed {name}={int(v)} is not a vertex of this mesh (it has "
                                   f"{count} points, ids 0-{count - 1}); give a vertex id of "
                                   "this mesh or an [x, y, z] position in its point space",
                                   prim=key)
                moved[name] = int(v) + start
            else:
                moved[name] = v
        base = seeds.get(face.prim_path)
        seeds[face.prim_path] = {**moved, **base} if isinstance(base, dict) else moved
        if seeds_origin is not None:
            seeds_origin[face.prim_path] = seeds_origin.get(face.prim_path, origin)
        report.add("info", key, f"its seeds are read as seeds of the face {face.prim_path} "
                   f"(ids +{start}, positions through its transform)", "landmark-seeds")


def _checked_job(command: str, path: str, out: OutputFolder | None, report: Report, *, source,
                 targets, overrides: dict, origin: str, front=None, seeds=None,
                 seeds_origin=None) -> Job:
    """Read the job and run every input rule (stage, mesh, job, output folder) before any
    work; every problem goes into the report; the first error is raised."""
    from facedt_usd.usd.read import inspect_job

    with report.timed("read"):
        job, problems = inspect_job(str(path), source=source,
                                    targets=list(targets) if targets else None,
                                    authoring=command in ("process", "validate"))
        if job is not None:
            _onto_faces(job, overrides, seeds, seeds_origin, report)
            problems += JOB_RULES.run(RunInputs(
                job, overrides, origin, None if out is None else out.root,
                _output_names(out) if out is not None else {}, front, seeds or {},
                seeds_origin or {}))
    for p in problems:
        report.add(p.severity, p.prim, p.message, p.rule)
    raise_for(problems)
    return job


def _held_input(ref, out: OutputFolder):
    """The input's root layer held open (:func:`~facedt_usd.usd.inputs.held_root_layer`) for
    the run: the output claim (:func:`_claim_outputs`), the read and the author open the file
    without parsing it again (~1.4 s a parse of a 548k-vertex text input; the layer holds
    ~36 MB). A flattened input or a path that is not a file holds nothing."""
    from facedt_usd.usd.inputs import held_root_layer

    if ref.flatten or not os.path.isfile(ref.path):
        return nullcontext()
    return held_root_layer(ref.path)


def _claim_outputs(out: OutputFolder, ref) -> None:
    """Before any work: refuse an input that composes a file this run would replace (a shot in
    OUTDIR sublayering an earlier delta there). From then on a stopped run clears what an
    earlier run left at the final names."""
    from facedt_usd.usd.inputs import used_layer_files

    if not ref.flatten and os.path.isfile(ref.path):
        clash = sorted(used_layer_files(ref.path) & {out.final(n) for n in out.names})
        if clash:
            raise AuthoringError(f"the input composes {clash[0]}, which this run would "
                                 "replace; choose another -o OUTDIR", prim=out.root)
    out.ready = True


def _make_folder(out: OutputFolder) -> None:
    try:
        os.makedirs(out.root, exist_ok=True)
    except OSError as exc:
        raise AuthoringError(f"cannot create the output folder ({exc.strerror}); choose "
                             "another -o OUTDIR", prim=out.root) from None


def _strict_inputs(report: Report, cfg: Config) -> None:
    """Under --strict a warning of the input rules stops the run before any work."""
    warn = report.warnings()
    if cfg.strict and warn:
        raise StrictError(f"{len(warn)} finding(s) of the input checks under --strict; first: "
                          f"{warn[0]}")


def _run(command: str, stage, outdir: str | None, stages, **kwargs) -> Report:
    """One run (``process``, ``landmarks``, ``validate``) with one BLAS thread.

    The arrays of this product are tall and thin ((n, 3) @ (3, 3) rotations, offsets, norms):
    OpenBLAS's threads split them for no gain and, on a machine shared with other work (a
    farm node, a workstation), spin waiting for each other: at 548k vertices a whole run took
    110 CPU s with numpy's default two threads and 85 s with one, the same bytes written
    (docs/performance.md §5). The product's own parallelism (``output.review_threads``, the
    transfer's builder threads) and ``facedt-usd batch --jobs`` use the cores instead. The
    limit (threadpoolctl) holds for the run and is lifted after it; it is process-wide, so
    runs on parallel threads of one process share it (a speed matter only: the results do not
    depend on BLAS's thread count).
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # a declared dependency; without it the run is slower, not different
        log.warning("threadpoolctl is not installed: BLAS keeps its default threads "
                    "(pip install threadpoolctl)")
        return _run_body(command, stage, outdir, stages, **kwargs)
    with threadpool_limits(limits=1, user_api="blas"):
        return _run_body(command, stage, outdir, stages, **kwargs)


def _run_body(command: str, stage, outdir: str | None, stages, *, source=None, targets=None,
              options=None, strict=None, progress=None, cancel=None, front=None,
              landmarks_json=None, landmarks=None, seeds=None) -> Report:
    from facedt_usd.usd.inputs import describe_input

    track = _Tracker(progress, cancel)
    report = Report(command=command)
    out, scratch = None, []
    held = ExitStack()
    t0 = time.perf_counter()
    try:
        if front is not None:
            parse_direction(front)  # a bad --front is a usage error before any work
        # read inside the run: a refused landmarks JSON still leaves its report
        overrides, origin, given_seeds, seeds_origin = _overrides(landmarks_json, landmarks,
                                                                  seeds)
        ref = describe_input(stage)
        if outdir is not None:
            names = [f"{ref.stem}.facedt.usda", f"{ref.stem}.facedt.usdc"]
            out = OutputFolder(outdir, names + ([ref.flattened_name] if ref.flatten else []))
            out.input = ref
            report.output_dir = out.root
        report.inputs = {"stage": ref.identifier if out is None else (
            ref.flattened_name if ref.flatten else out.relative(ref.path)),
            "source": source, "targets": list(targets or [])}
        if out is not None:
            # the input's root layer parsed once for the claim, the read and the author
            held.enter_context(_held_input(ref, out))
            _claim_outputs(out, ref)
        track.step("read", 0, 1, ref.identifier)
        job = _checked_job(command, _input_file(ref, out, scratch), out, report, source=source,
                           targets=targets, overrides=overrides, origin=origin, front=front,
                           seeds=given_seeds, seeds_origin=seeds_origin)
        cfg = _config(job, options, strict)
        report.config = cfg.to_dict()
        report.inputs.update({
            "source": job.source.prim_path,
            "targets": [t.prim_path for t in job.targets],
            "up_axis": job.up_axis, "meters_per_unit": job.meters_per_unit,
            "job_prim": job.job_prim,
            "source_shapes": [b.name for b in job.source.blend_shapes],
        })
        if given_seeds:
            report.inputs["seeds"] = _plain_seeds(given_seeds)
        if command in ("process", "validate"):
            _existing_shapes(job, cfg, report)
        _strict_inputs(report, cfg)
        if out is not None:
            _make_folder(out)
        track.step("read", 1, 1, ref.identifier)
        ctx = RunContext(cfg, report, track, None if out is None else Path(out.root),
                         cancel=track.check, front=front, overrides=dict(overrides),
                         seeds=_parsed_seeds(job, given_seeds, seeds_origin))
        stages(job, ctx, out)
        if cfg.strict and report.warnings():
            warn = report.warnings()
            raise StrictError(f"{len(warn)} finding(s) under --strict; first: {warn[0]}")
        if out is not None:
            track.step("commit", 0, 1, out.root)
            report.outputs["timings"] = TIMINGS
        report.timings["total"] = time.perf_counter() - t0
        report.status = "ok"
        if out is not None:
            out.commit(report.to_dict(), report.timings_dict())
        return report
    except BaseException as exc:
        if out is not None and out.committed:
            raise  # a SIGINT held back during the renames, delivered after a complete run
        _ended(report, exc, track)
        report.timings["total"] = time.perf_counter() - t0
        if out is not None:
            keep = out.ready and _write_failure_review(exc, report, out)
            out.abandon(report.to_dict(), keep_review=keep)
        try:
            exc.report = report
        except AttributeError:
            pass
        raise
    finally:
        held.close()
        for tmp in scratch:
            tmp.cleanup()


def _existing_shapes(job: Job, cfg: Config, report: Report) -> None:
    """The ``existing-shapes`` check, before any work: a target mesh whose binding (or whose
    skeleton's animation) already has names of the source's shapes is refused under
    ``output.existing_shapes = error`` (AuthoringError, exit 9; every such mesh listed), else
    the names it replaces or keeps are reported."""
    names = {b.name for b in job.source.blend_shapes}
    mode = cfg.output.existing_shapes
    problems = []
    for target in job.targets:
        for mesh, have in target.existing_shapes:
            clash = [n for n in have if n in names]
            if not clash:
                continue
            listed = ", ".join(clash[:6]) + (f" and {len(clash) - 6} more" if len(clash) > 6
                                             else "")
            if mode == "error":
                msg = (f"already has {len(clash)} blend shape(s) named as the source's "
                       f"({listed}): pass --set output.existing_shapes=replace to author the "
                       "transferred shapes in their place, or =keep to keep its own and "
                       "transfer only the others, or give the target without its shapes")
                problems.append(Problem("existing-shapes", "error", mesh, msg, AuthoringError))
            elif mode == "replace":
                problems.append(Problem(
                    "existing-shapes", "info", mesh,
                    f"its own shapes {listed} are replaced by the transferred ones "
                    "(output.existing_shapes = replace; its BlendShape prims stay in its "
                    "layer, unbound; its animation keeps those channels)"))
            else:
                problems.append(Problem(
                    "existing-shapes", "info", mesh,
                    f"keeps its own shapes {listed}; the source's of those names are not "
                    "authored on it (output.existing_shapes = keep)"))
    for p in problems:
        report.add(p.severity, p.prim, p.message, p.rule)
    raise_for(problems)


def _plain_seeds(seeds: dict) -> dict:
    """The seeds given from outside as JSON data ``{prim: {name: id or [x, y, z]}}`` (checked
    by the ``landmark-seeds`` rule before this), key-sorted."""
    out = {}
    for prim in sorted(seeds):
        pts = seeds[prim] or {}
        out[prim] = {n: ([float(c) for c in pts[n]] if np.ndim(pts[n]) else int(pts[n]))
                     for n in sorted(pts)}
    return out


def _wrapper_input(out: OutputFolder, cfg: Config) -> str:
    """The asset path by which the wrapper sublayers the input (``output.input_path``)."""
    from facedt_usd.usd.author import input_asset_path

    ref = out.input
    if ref.flatten:  # the flattened input ships with the outputs
        final = out.final(ref.flattened_name)
        return final if cfg.output.input_path == "absolute" else "./" + ref.flattened_name
    return input_asset_path(cfg.output.input_path, ref.identifier, ref.path, out.root)


def _staged_layers(write, job: Job, cfg: Config, out: OutputFolder, report: Report,
                   data) -> dict:
    """Write the delta and the wrapper into the staging folder; their staged paths by key."""
    paths = write(job, data, out.open(), _provenance(job.stage_path, cfg, job),
                  input_path=_wrapper_input(out, cfg), stem=out.input.stem)
    report.outputs.update({k: out.relative(v) for k, v in paths.items()})
    if out.input.flatten:
        report.outputs["input"] = out.input.flattened_name
    return paths


def _check_layers(paths: dict, results, faces, ctx: RunContext, out: OutputFolder) -> None:
    """Check the staged layers as they will resolve from the output folder: UsdSkel
    evaluation of every shape (``output.verify``; not for ``landmarks``) and the output rules
    (UsdValidation)."""
    from facedt_usd.usd.author import verification_layer
    from facedt_usd.usd.check import held_layers

    report = ctx.report
    ctx.step("verify", 0, 1, report.outputs["wrapper"])
    staged = {out.final(out.relative(p)): p for p in paths.values()}
    if out.input.flatten:
        staged[out.final(out.input.flattened_name)] = out.staged(out.input.flattened_name)
    layer = verification_layer(paths["wrapper"], out.final(report.outputs["wrapper"]), staged)
    if results is not None:
        with held_layers(layer.identifier):  # one parse of the layers for every check
            _verify_and_validate(layer, paths, results, faces, ctx)
    ctx.step("verify", 1, 1, "")


def _verify_and_validate(layer, paths: dict, results, faces, ctx: RunContext) -> None:
    """``output.verify``'s UsdSkel evaluation and the output rules on the staged layers."""
    from facedt_usd.usd.check import OUTPUT_RULES, verify_outputs

    cfg, report = ctx.config, ctx.report
    if cfg.output.verify:
        with report.timed("verify"):
            # tolerance relative to the smallest target (local units)
            tol = min(cfg.output.verify_tolerance * f.mesh.face_size / f.frame.scale
                      for f in faces[1:])
            report.outputs["verify"] = verify_outputs(layer.identifier, results, tol)
    with report.timed("validate"):
        counts = {}
        for key, target in (("wrapper", layer.identifier), ("delta", paths["delta"])):
            problems = OUTPUT_RULES.run(target)
            counts[key] = len(problems)
            for p in problems:
                report.add(p.severity, report.outputs[key], p.message, "validate")
        report.outputs["validation_errors"] = counts


def _process_stages(job: Job, ctx: RunContext, out: OutputFolder) -> None:
    """landmarks -> transfer per target -> author -> verify -> validate -> review."""
    from facedt_usd.usd.author import write_outputs
    from facedt_usd.usd.check import held_layers

    cfg, report = ctx.config, ctx.report
    welded, welds = _welded(job)
    _welded_overrides(ctx, job, welds)
    faces = prepare_faces(welded, ctx)
    results, solved = [], []  # per target: in the input's numbering / in the welded faces'
    for i, tgt in enumerate(faces[1:]):
        ctx.step("transfer", i, len(faces) - 1, tgt.input.prim_path)
        res = transfer_target(welded, ctx, faces[0], tgt)
        solved.append(res)
        results.append(unweld_result(res, welds[i + 1], welds[0]))
    ctx.step("transfer", len(faces) - 1, len(faces) - 1, "")
    # faces made of several prims: one result per part mesh, in its own local space
    results = [r for res, tgt in zip(results, job.targets)
               for r in (split_result(res, tgt) if tgt.parts else [res])]
    results = _onto_existing_shapes(results, job, cfg, report)
    ctx.step("author", 0, 1, "")
    with held_layers(job.stage_path):  # the input parsed once for the author and the checks
        with report.timed("author"):
            paths = _staged_layers(partial(write_outputs,
                                           existing_shapes=cfg.output.existing_shapes),
                                   job, cfg, out, report, results)
        ctx.step("author", 1, 1, report.outputs["wrapper"])
        _check_layers(paths, results, faces, ctx, out)
    if cfg.output.review:
        with report.timed("review"):
            _write_reviews(faces, ctx, out, solved)  # the review draws the welded faces


def _onto_existing_shapes(results: list, job: Job, cfg: Config, report: Report) -> list:
    """``output.existing_shapes`` on the per-mesh results to author: under ``keep`` a mesh's
    shapes named as one it already has are dropped (its own stay bound and are not checked as
    ours); under either mode those shapes are marked in the report (``existing``: ``kept`` /
    ``replaced``). The ``error`` mode refused such targets before any work."""
    keep = cfg.output.existing_shapes == "keep"
    have = {mesh: set(names) for t in job.targets for mesh, names in t.existing_shapes}
    face_of = {p[0]: t.prim_path for t in job.targets for p in t.parts}
    out = []
    for r in results:
        names = have.get(r.prim_path, set())
        hit = [s.name for s in r.shapes if s.name in names]
        entry = report.targets.get(face_of.get(r.prim_path, r.prim_path), {}).get("shapes", {})
        for n in hit:
            if n in entry:
                entry[n]["existing"] = "kept" if keep else "replaced"
        if keep and hit:
            r = replace(r, shapes=tuple(s for s in r.shapes if s.name not in names))
        out.append(r)
    return out


def _welded(job: Job) -> tuple[Job, list]:
    """The job the solve runs on (collapsed edges and the targets' unwelded seams welded,
    zero-area triangles left out: :mod:`facedt_usd.weld`), and per face (source first) the
    map back (None when the face is unchanged)."""
    src = weld_face(job.source)
    tgts = [weld_face(t, seams=True) for t in job.targets]
    welded = replace(job, source=src[0], targets=tuple(t[0] for t in tgts))
    return welded, [src[1]] + [t[1] for t in tgts]


def _welded_overrides(ctx: RunContext, job: Job, welds: list) -> None:
    """Landmark ids and seeds given for a welded face, renumbered onto its welded vertices."""
    for face, weld in zip((job.source, *job.targets), welds):
        if weld is not None and face.prim_path in ctx.overrides:
            ids = np.asarray(ctx.overrides[face.prim_path], dtype=np.float64).astype(np.int64)
            ctx.overrides[face.prim_path] = weld_ids(ids, weld)
        if weld is not None and face.prim_path in ctx.seeds:
            s = ctx.seeds[face.prim_path]
            v = weld_ids(np.array(list(s.ids.values()), np.int64), weld)
            ctx.seeds[face.prim_path] = replace(s, ids=dict(zip(s.ids, v.tolist())))


def _parsed_seeds(job: Job, seeds: dict, origins: dict) -> dict:
    """{prim path: Seeds} of the seeds given from outside (the ``landmark-seeds`` rule has
    accepted them; positions snapped on the face's own points)."""
    faces = {f.prim_path: f for f in (job.source, *job.targets)}
    return {prim: face_seeds(faces[prim], seeds, origins) for prim in seeds if prim in faces}


def _landmarks_stages(job: Job, ctx: RunContext, out: OutputFolder) -> None:
    """landmarks -> landmark primvars -> review."""
    from facedt_usd.usd.author import write_landmarks_only

    report = ctx.report
    welded, welds = _welded(job)
    _welded_overrides(ctx, job, welds)
    faces = prepare_faces(welded, ctx)
    ids = {}
    for f, weld, face in zip(faces, welds, (job.source, *job.targets)):
        v = f.landmarks.vertex_ids.copy()
        v[~f.landmarks.used] = -1
        v = unweld_ids(v, weld)
        f = replace(f, input=face)  # split by the original parts
        if f.input.parts:  # a face made of several prims: ids per part mesh
            ids.update(split_ids(v, f.input))
        else:
            ids[f.input.prim_path] = v
    ctx.step("author", 0, 1, "")
    with report.timed("author"):
        paths = _staged_layers(write_landmarks_only, job, ctx.config, out, report, ids)
    ctx.step("author", 1, 1, report.outputs["wrapper"])
    _check_layers(paths, None, faces, ctx, out)
    with report.timed("review"):
        _write_reviews(faces, ctx, out)


def _validate_stages(job: Job, ctx: RunContext, out=None) -> None:
    """Per-face figures of a job the input rules accepted (nothing is written)."""
    for face in (job.source, *job.targets):
        m = FaceMesh(face.points, face.face_vertex_counts, face.face_vertex_indices,
                     name=face.prim_path)
        ctx.report.faces[face.prim_path] = {
            "points": m.n_points, "triangles": int(len(m.triangles)),
            "components": int(m.components.max() + 1),
            "boundary_loops": len(m.boundary_loops),
            "blend_shapes": [b.name for b in face.blend_shapes],
            "existing_shapes": list(dict.fromkeys(n for _, names in face.existing_shapes
                                                  for n in names)),
            "landmark_override": face.landmarks is not None,
            "seeded": _seed_names(ctx, face),
        }


def _seed_names(ctx: RunContext, face) -> list:
    """Names of the seeds a run would use on ``face`` ([] when none, or when ids win)."""
    if face.prim_path in ctx.overrides or face.landmarks is not None:
        return []
    seeds = ctx.seeds.get(face.prim_path) or face_seeds(face, {})
    return [] if seeds is None else list(seeds.ids)


def _overrides(landmarks_json: str | None, landmarks: dict | None,
               seeds: dict | None = None) -> tuple[dict, str, dict, dict]:
    """Landmark overrides (raw values, judged by the ``landmark-overrides`` rule) and seeds
    (raw, judged by the ``landmark-seeds`` rule) from the JSON file and the plain data (the
    data wins for a prim named in both; seeds merge name by name), and their origins:
    (overrides, origin, {prim: seeds}, {prim: seeds origin})."""
    entries = _read_landmarks_json(landmarks_json)
    out = {k: v for k, v in entries.items() if not isinstance(v, dict)}
    given = {k: dict(v["seeds"]) if set(v) == {"seeds"} and isinstance(v["seeds"], dict)
             else v for k, v in entries.items() if isinstance(v, dict)}
    where = {k: f"landmarks JSON {landmarks_json}: seeds" for k in given}
    origins = [f"landmarks JSON {landmarks_json}"] if landmarks_json else []
    if landmarks is not None:
        if not isinstance(landmarks, dict):
            raise UsageError("landmarks= must map prim paths to lists of 68 vertex ids "
                             '({"/prim/path": [68 ids, -1 unused]})', prim="landmarks")
        out.update({str(k): v for k, v in landmarks.items()})
        origins.append("landmarks given to the API")
    if seeds is not None:
        if not isinstance(seeds, dict):
            raise UsageError("seeds= must map prim paths to seeds "
                             '({"/prim/path": {"nose_tip": 1234, "eye_right": [x, y, z]}})',
                             prim="seeds")
        for k, v in seeds.items():
            k = str(k)
            base = given.get(k)
            given[k] = ({**base, **v} if isinstance(base, dict) and isinstance(v, dict)
                        else v)
            where[k] = ("seeds (--seed or api seeds=)" if k not in where
                        else where[k] + " and --seed / api seeds=")
    return out, " and ".join(origins) or "overrides", given, where


def process(stage, outdir: str, *, source: str | None = None,
            targets: list[str] | None = None, options: dict | None = None,
            front=None, landmarks_json: str | None = None, landmarks: dict | None = None,
            seeds: dict | None = None, strict: bool | None = None,
            progress: Progress | None = None, cancel=None) -> Report:
    """Run the whole transfer on a shot.

    Parameters
    ----------
    stage : str, os.PathLike or Usd.Stage
        Input stage (``.usda``/``.usdc``/``.usdz`` file, or an open stage); never written.
    outdir : str
        Output folder: ``<stem>.facedt.usda`` (wrapper), ``<stem>.facedt.usdc`` (delta layer),
        ``review/``, ``timings.json``, ``report.json`` (see :mod:`facedt_usd.outputs`).
    source, targets : prim paths overriding the job prim.
    options : ``{"stage.option": value}`` overrides (see :mod:`facedt_usd.config`).
    front : direction the faces look towards in world space (``"+Z"``, ``"-Y"``...).
    landmarks_json : file ``{"/prim/path": [68 vertex ids]}`` used instead of detection.
    landmarks : the same as plain data, ``{"/prim/path": [68 ids, -1 unused]}``; wins over the
        file for a prim named in both.
    seeds : ``{"/prim/path": {"eye_right": id or [x, y, z], "eye_left": ..., "nose_tip": ...,
        "mouth_right": ..., "mouth_left": ...}}`` (two to five; positions in the mesh's local
        point space): they start the detector on a face it refuses or gets wrong
        (:mod:`facedt_usd.landmarks.seeds`); merged name by name over the landmarks JSON's
        ``{"seeds": {...}}`` entry; landmark ids for the same prim win (a warning says so).
    strict : promote warnings to a StrictError.
    progress : callback ``progress(stage, done, total, message)`` (see the module docstring).
    cancel : ``threading.Event`` or callable; once set the run stops (CancelledError).

    Every input rule (:mod:`facedt_usd.checks`) runs first; the first error is raised, with
    every finding in the report. Returns the Report (``status == "ok"``). Raises FaceDTError
    (``exc.report`` is the report written), or re-raises KeyboardInterrupt / a callback's
    exception after writing the report.
    """
    return _run("process", stage, outdir, _process_stages, source=source, targets=targets,
                options=options, strict=strict, progress=progress, cancel=cancel, front=front,
                landmarks_json=landmarks_json, landmarks=landmarks, seeds=seeds)


def landmarks(stage, outdir: str, *, source: str | None = None,
              targets: list[str] | None = None, options: dict | None = None, front=None,
              landmarks_json: str | None = None, landmarks: dict | None = None,
              seeds: dict | None = None, strict: bool | None = None,
              progress: Progress | None = None, cancel=None) -> Report:
    """Detect landmarks on every face; write review images and the landmark primvars only.
    Parameters as for :func:`process`."""
    return _run("landmarks", stage, outdir, _landmarks_stages, source=source, targets=targets,
                options=options, strict=strict, progress=progress, cancel=cancel, front=front,
                landmarks_json=landmarks_json, landmarks=landmarks, seeds=seeds)


def validate(stage, *, source: str | None = None, targets: list[str] | None = None,
             options: dict | None = None, strict: bool | None = None,
             landmarks_json: str | None = None, landmarks: dict | None = None,
             seeds: dict | None = None) -> Report:
    """Run every input rule ``process`` runs before its solve (the SkelRoot check of the
    targets included, the landmark ids given as for :func:`process`) and report every finding
    at once; nothing is written. ``stage`` is a path or a Usd.Stage, as for :func:`process`.

    Raises the first error's FaceDTError (exit code) with the full report as ``exc.report``.
    """
    return _run("validate", stage, None, _validate_stages, source=source, targets=targets,
                options=options, strict=strict, landmarks_json=landmarks_json,
                landmarks=landmarks, seeds=seeds)
