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
11) after writing a report with ``status: "cancelled"`` and no outputs.

Every deliberate failure is a :class:`~facedt_usd.errors.FaceDTError` with an exit code; the report
is written (with the error) before it propagates, so a hook always finds ``report.json``; the
exception carries the Report as ``exc.report``.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import facedt_usd.usd  # noqa: F401  (registers the USD schema before any stage is opened)
from facedt_usd import __version__
from facedt_usd.config import Config
from facedt_usd.errors import AuthoringError, CancelledError, FaceDTError, StrictError, UsageError
from facedt_usd.job import Job
from facedt_usd.mesh import FaceMesh
from facedt_usd.outputs import REVIEW, TIMINGS, OutputFolder
from facedt_usd.parts import split_ids, split_result
from facedt_usd.pipeline import PreparedFace, Progress, prepare_faces, transfer_target
from facedt_usd.report import Report
from facedt_usd.usd.author import file_sha256

log = logging.getLogger(__name__)

__all__ = ["process", "landmarks", "validate", "Progress"]


def _noop(stage: str, done: int, total: int, message: str = "") -> None:
    pass


def _config(job: Job, options: dict | None, strict: bool | None) -> Config:
    cfg = Config.from_dict(job.options)
    cfg = Config.from_dict(options or {}, base=cfg)
    if strict is not None:
        cfg = Config.from_dict({"strict": strict}, base=cfg)
    return cfg


def _parse_overrides(data: dict, where: str) -> dict:
    """{prim path: (68,) int64} from ``{"/Prim/Path": [68 ids, -1 unused]}``."""
    out = {}
    for prim, ids in data.items():
        arr = np.asarray(ids)
        if arr.shape != (68,) or not np.issubdtype(arr.dtype, np.integer):
            raise UsageError(f"entry {prim!r} must be a list of 68 integers (-1 for unused)",
                             prim=where)
        out[str(prim)] = arr.astype(np.int64)
    return out


def _read_landmarks_json(path: str | None) -> dict:
    """{prim path: (68,) int64} from a JSON file ``{"/Prim/Path": [68 ids, -1 unused]}``."""
    if not path:
        return {}
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise UsageError(f"cannot read landmarks JSON: {exc}", prim=str(path)) from None
    if not isinstance(data, dict):
        raise UsageError("landmarks JSON must map prim paths to lists of 68 vertex ids",
                         prim=str(path))
    return _parse_overrides(data, str(path))


def _write_reviews(faces: list[PreparedFace], out: OutputFolder, report: Report,
                   progress: Progress = _noop) -> None:
    from facedt_usd.review import write_contact_sheet, write_face_review

    folder = Path(out.staged(REVIEW))
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(faces):
        progress("review", i, len(faces), f.input.prim_path)
        exr = folder / f"{f.review_name}.exr"
        png = folder / f"{f.review_name}.png"
        write_face_review(str(exr), str(png), f.landmarks, title=f.input.prim_path,
                          metadata={"facedt:prim": f.input.prim_path,
                                    "facedt:version": __version__})
        report.faces[f.input.prim_path]["review_exr"] = out.relative(exr)
        report.faces[f.input.prim_path]["review_png"] = out.relative(png)
    sheet = folder / "contact_sheet.png"
    write_contact_sheet(str(sheet), [(f.input.prim_path, str(folder / f"{f.review_name}.png"))
                                     for f in faces])
    report.outputs["contact_sheet"] = out.relative(sheet)
    progress("review", len(faces), len(faces), "")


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
    """The run's progress relay: remembers the current stage, checks ``cancel`` at every call
    and marks an exception raised by the caller's callbacks, so the report can say so."""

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
        self.check()
        try:
            self.callback(stage, done, total, message)
        except BaseException as exc:
            self.callback_error = exc
            raise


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


def _overrides(landmarks_json: str | None, landmarks: dict | None) -> dict:
    """Landmark overrides from the JSON file and the plain data (the data wins per prim)."""
    out = _read_landmarks_json(landmarks_json)
    if landmarks is not None:
        if not isinstance(landmarks, dict):
            raise UsageError("landmarks must map prim paths to lists of 68 vertex ids",
                             prim="landmarks")
        out.update(_parse_overrides(landmarks, "landmarks"))
    return out


def _check_override_prims(overrides: dict, job: Job) -> None:
    faces = [job.source.prim_path, *(t.prim_path for t in job.targets)]
    unknown = sorted(set(overrides) - set(faces))
    if unknown:
        raise UsageError(f"landmark ids are given for {', '.join(unknown)}, which is not a face "
                         f"of this job ({', '.join(faces)}); fix the prim path", prim=unknown[0])


def _check_outputs(out: OutputFolder, ref) -> None:
    """Before any work: the output folder is usable and the input composes no file this run
    would replace (a shot in OUTDIR that sublayers an earlier delta there)."""
    from facedt_usd.usd.inputs import used_layer_files

    out.check()
    if not ref.flatten and os.path.isfile(ref.path):
        clash = sorted(used_layer_files(ref.path) & {out.final(n) for n in out.names})
        if clash:
            raise AuthoringError(f"the input composes {clash[0]}, which this run would "
                                 "replace; choose another -o OUTDIR", prim=out.root)
    out.ready = True


def _read(ref, out: OutputFolder | None, scratch: list, source, targets, command: str) -> Job:
    """Read the job from the input path, or from the flattened stage."""
    from facedt_usd.usd.inputs import flatten_input
    from facedt_usd.usd.read import read_job

    path = ref.path
    if ref.flatten:
        if out is not None:
            path = out.staged(ref.flattened_name)
        else:  # validate: nothing is kept
            scratch.append(tempfile.TemporaryDirectory(prefix="facedt-validate-"))
            path = os.path.join(scratch[-1].name, ref.flattened_name)
        flatten_input(ref, path)
    return read_job(path, source=source, targets=list(targets) if targets else None,
                    authoring=command == "process")


def _run(command: str, stage, outdir: str, body, *, source=None, targets=None,
         options=None, strict=None, progress=None, cancel=None, read_only=False,
         overrides=None) -> Report:
    from facedt_usd.usd.inputs import describe_input

    track = _Tracker(progress, cancel)
    report = Report(command=command)
    out, scratch = None, []
    t0 = time.perf_counter()
    try:
        ref = describe_input(stage)
        names = [f"{ref.stem}.facedt.usda", f"{ref.stem}.facedt.usdc"]
        if ref.flatten:
            names.append(ref.flattened_name)
        if not read_only:
            out = OutputFolder(outdir, names)
            out.input = ref
            report.output_dir = out.root
        given = ref.identifier if out is None else (
            ref.flattened_name if ref.flatten else out.relative(ref.path))
        report.inputs = {"stage": given, "source": source, "targets": list(targets or [])}
        if out is not None:
            _check_outputs(out, ref)
        track("read", 0, 1, ref.identifier)
        with report.timed("read"):
            job = _read(ref, out, scratch, source, targets, command)
        _check_override_prims(overrides or {}, job)
        cfg = _config(job, options, strict)
        report.config = cfg.to_dict()
        report.inputs.update({
            "source": job.source.prim_path,
            "targets": [t.prim_path for t in job.targets],
            "up_axis": job.up_axis, "meters_per_unit": job.meters_per_unit,
            "job_prim": job.job_prim,
            "source_shapes": [b.name for b in job.source.blend_shapes],
        })
        track("read", 1, 1, ref.identifier)
        body(job, cfg, report, out, track)
        if cfg.strict and report.warnings():
            warn = report.warnings()
            raise StrictError(f"{len(warn)} finding(s) under --strict; first: {warn[0]}")
        if out is not None:
            track("commit", 0, 1, out.root)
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
            out.abandon(report.to_dict())
        try:
            exc.report = report
        except AttributeError:
            pass
        raise
    finally:
        for tmp in scratch:
            tmp.cleanup()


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


def _check_layers(paths: dict, results, faces, cfg: Config, out: OutputFolder,
                  report: Report, progress: Progress) -> None:
    """Check the staged layers as they will resolve from the output folder: UsdSkel
    evaluation of every shape (``output.verify``; not for ``landmarks``) and UsdValidation."""
    from facedt_usd.usd.author import verification_layer
    from facedt_usd.usd.check import validate as validate_layer
    from facedt_usd.usd.check import verify_outputs

    progress("verify", 0, 1, report.outputs["wrapper"])
    staged = {out.final(out.relative(p)): p for p in paths.values()}
    if out.input.flatten:
        staged[out.final(out.input.flattened_name)] = out.staged(out.input.flattened_name)
    layer = verification_layer(paths["wrapper"], out.final(report.outputs["wrapper"]), staged)
    if results is None:
        progress("verify", 1, 1, "")
        return
    if cfg.output.verify:
        with report.timed("verify"):
            # tolerance relative to the smallest target (local units)
            tol = min(cfg.output.verify_tolerance * f.mesh.face_size / f.frame.scale
                      for f in faces[1:])
            report.outputs["verify"] = verify_outputs(layer.identifier, results, tol)
    with report.timed("validate"):
        counts = {}
        for key, target in (("wrapper", layer.identifier), ("delta", paths["delta"])):
            errors = validate_layer(target)
            counts[key] = len(errors)
            for e in errors:
                report.add("warning", report.outputs[key], f"UsdValidation: {e}", "validate")
        report.outputs["validation_errors"] = counts
    progress("verify", 1, 1, "")


def process(stage, outdir: str, *, source: str | None = None,
            targets: list[str] | None = None, options: dict | None = None,
            front=None, landmarks_json: str | None = None, landmarks: dict | None = None,
            strict: bool | None = None, progress: Progress | None = None,
            cancel=None) -> Report:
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
    strict : promote warnings to a StrictError.
    progress : callback ``progress(stage, done, total, message)`` (see the module docstring).
    cancel : ``threading.Event`` or callable; once set the run stops (CancelledError).

    Returns the Report (``status == "ok"``). Raises FaceDTError (``exc.report`` is the report
    written), or re-raises KeyboardInterrupt / a callback's exception after writing the report.
    """
    overrides = _overrides(landmarks_json, landmarks)

    def body(job, cfg, report, out, progress):
        from facedt_usd.usd.author import write_outputs

        faces = prepare_faces(job, cfg, overrides, front, report, progress)
        results = []
        for i, tgt in enumerate(faces[1:]):
            progress("transfer", i, len(faces) - 1, tgt.input.prim_path)
            results.append(transfer_target(job, cfg, faces[0], tgt, report, progress))
        progress("transfer", len(faces) - 1, len(faces) - 1, "")
        # faces made of several prims: one result per part mesh, in its own local space
        results = [r for res, tgt in zip(results, job.targets)
                   for r in (split_result(res, tgt) if tgt.parts else [res])]
        progress("author", 0, 1, "")
        with report.timed("author"):
            paths = _staged_layers(write_outputs, job, cfg, out, report, results)
        progress("author", 1, 1, report.outputs["wrapper"])
        _check_layers(paths, results, faces, cfg, out, report, progress)
        if cfg.output.review:
            with report.timed("review"):
                _write_reviews(faces, out, report, progress)

    return _run("process", stage, outdir, body, source=source, targets=targets,
                options=options, strict=strict, progress=progress, cancel=cancel,
                overrides=overrides)


def landmarks(stage, outdir: str, *, source: str | None = None,
              targets: list[str] | None = None, options: dict | None = None, front=None,
              landmarks_json: str | None = None, landmarks: dict | None = None,
              strict: bool | None = None, progress: Progress | None = None,
              cancel=None) -> Report:
    """Detect landmarks on every face; write review images and the landmark primvars only.
    Parameters as for :func:`process`."""
    overrides = _overrides(landmarks_json, landmarks)

    def body(job, cfg, report, out, progress):
        from facedt_usd.usd.author import write_landmarks_only

        faces = prepare_faces(job, cfg, overrides, front, report, progress)
        ids = {}
        for f in faces:
            v = f.landmarks.vertex_ids.copy()
            v[~f.landmarks.used] = -1
            if f.input.parts:  # a face made of several prims: ids per part mesh
                ids.update(split_ids(v, f.input))
            else:
                ids[f.input.prim_path] = v
        progress("author", 0, 1, "")
        with report.timed("author"):
            paths = _staged_layers(write_landmarks_only, job, cfg, out, report, ids)
        progress("author", 1, 1, report.outputs["wrapper"])
        _check_layers(paths, None, faces, cfg, out, report, progress)
        with report.timed("review"):
            _write_reviews(faces, out, report, progress)

    return _run("landmarks", stage, outdir, body, source=source, targets=targets,
                options=options, strict=strict, progress=progress, cancel=cancel,
                overrides=overrides)


def validate(stage, *, source: str | None = None, targets: list[str] | None = None,
             options: dict | None = None, strict: bool | None = None) -> Report:
    """Read the job and check every face's mesh; nothing is written."""

    def body(job, cfg, report, out, progress):
        for face in (job.source, *job.targets):
            m = FaceMesh(face.points, face.face_vertex_counts, face.face_vertex_indices,
                         name=face.prim_path)
            report.faces[face.prim_path] = {
                "points": m.n_points, "triangles": int(len(m.triangles)),
                "components": int(m.components.max() + 1),
                "boundary_loops": len(m.boundary_loops),
                "blend_shapes": [b.name for b in face.blend_shapes],
                "landmark_override": face.landmarks is not None,
            }
            if not face.blend_shapes and face is job.source and face.time_samples is None:
                report.add("error", face.prim_path, "the source has no blend shapes", "job")

    return _run("validate", stage, "", body, source=source, targets=targets, options=options,
                strict=strict, read_only=True)
