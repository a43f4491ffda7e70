"""The one entry point for the CLI and publish hooks.

    from facedt_usd import api
    report = api.process("shot.usda", "out/shot")        # raises FaceDTError subclasses
    print(report.exit_code, report.outputs["wrapper"])

:func:`process` reads the job from the stage, lands 68 landmarks on every face, builds the
source→target correspondence, transfers every shape (one factorization per target, one solve per
shape), authors the result non-destructively, checks it with Pixar's UsdSkel, writes review images
and ``report.json``. :func:`landmarks` stops after the landmarks (review images + primvars) so a
TD can check a face before a full run. :func:`validate` only reads and checks the job.

Every deliberate failure is a :class:`~facedt_usd.errors.FaceDTError` with an exit code; the report
is written (with the error) before it propagates, so a hook always finds ``report.json``.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import facedt_usd.usd  # noqa: F401  (registers the USD schema before any stage is opened)
from facedt_usd import __version__
from facedt_usd.checks import raise_for
from facedt_usd.checks.job import JOB_RULES, RunInputs
from facedt_usd.config import Config
from facedt_usd.errors import AuthoringError, FaceDTError, StrictError, UsageError
from facedt_usd.frame import parse_direction
from facedt_usd.job import Job
from facedt_usd.mesh import FaceMesh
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
    """{prim path: raw values} from a JSON file ``{"/Prim/Path": [68 ids, -1 unused]}``; the
    values are judged by the ``landmark-overrides`` rule (LandmarkIds.parse)."""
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
                         '({"/prim/path": [68 ids, -1 unused]})', prim=str(path))
    return {str(k): v for k, v in data.items()}


def _write_reviews(faces: list[PreparedFace], ctx: RunContext, results=()) -> None:
    from facedt_usd.review import write_run_review

    mm = 1000.0 * float(ctx.report.inputs.get("meters_per_unit") or 1.0)
    write_run_review(ctx.outdir / "review", faces, list(results), ctx.report, ctx.config, mm,
                     metadata={"facedt:version": __version__}, progress=ctx.step)


def _write_failure_review(exc: FaceDTError, report: Report, out: Path) -> None:
    """The refused face's image and page (a LandmarkError that carries its best view)."""
    if getattr(exc, "review", None) is None or not report.config.get("output", {}).get(
            "review", True):
        return
    from facedt_usd.review import write_failure_review

    try:
        write_failure_review(out / "review", exc, report,
                             report.config.get("landmarks", {}).get("min_confidence"))
    except (OSError, FaceDTError) as err:
        log.warning("could not write the failure review: %s", err)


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


def _output_names(command: str, stage_path: str, outdir: Path) -> dict:
    """{role: (path, "file"/"folder")} the command writes in ``outdir`` (for the output rule)."""
    if command == "validate":
        return {}
    stem = Path(stage_path).stem
    return {"wrapper": (str(outdir / f"{stem}.facedt.usda"), "file"),
            "delta": (str(outdir / f"{stem}.facedt.usdc"), "file"),
            "report": (str(outdir / "report.json"), "file"),
            "review": (str(outdir / "review"), "folder")}


def _checked_job(command: str, path: str, outdir: Path | None, report: Report, *, source,
                 targets, overrides: dict, origin: str, front=None) -> Job:
    """Read the job and run every input rule (stage, mesh, job, output folder) before any
    work; every problem goes into the report; the first error is raised."""
    from facedt_usd.usd.read import inspect_job

    with report.timed("read"):
        job, problems = inspect_job(str(path), source=source,
                                    targets=list(targets) if targets else None,
                                    authoring=command in ("process", "validate"))
        if job is not None:
            problems += JOB_RULES.run(RunInputs(
                job, overrides, origin, None if outdir is None else str(outdir),
                _output_names(command, job.stage_path, outdir) if outdir else {}, front))
    for p in problems:
        report.add(p.severity, p.prim, p.message, p.rule)
    raise_for(problems)
    return job


def _finish(report: Report, ctx: RunContext) -> Report:
    cfg = ctx.config
    if cfg.strict:
        warn = report.warnings()
        if warn:
            raise StrictError(f"{len(warn)} finding(s) under --strict; first: {warn[0]}")
    if ctx.outdir is not None:
        report.write(str(ctx.outdir / "report.json"))
    return report


def _strict_inputs(report: Report, cfg: Config) -> None:
    """Under --strict a warning of the input rules stops the run before any work."""
    warn = report.warnings()
    if cfg.strict and warn:
        raise StrictError(f"{len(warn)} finding(s) of the input checks under --strict; first: "
                          f"{warn[0]}")


def _run(command: str, path: str, outdir: str | None, stages, *, source=None, targets=None,
         options=None, strict=None, progress=None, front=None, overrides=None,
         origin="overrides", landmarks_json=None) -> Report:
    out = Path(outdir) if outdir is not None else None
    report = Report(command=command)
    report.inputs = {"stage": str(path), "source": source, "targets": list(targets or [])}
    t0 = time.perf_counter()
    try:
        if front is not None:
            parse_direction(front)  # a bad --front is a usage error before any work
        if landmarks_json:
            overrides = {**(overrides or {}), **_read_landmarks_json(landmarks_json)}
            origin = f"landmarks JSON {landmarks_json}"
        job = _checked_job(command, path, out, report, source=source, targets=targets,
                           overrides=overrides or {}, origin=origin, front=front)
        cfg = _config(job, options, strict)
        report.config = cfg.to_dict()
        report.inputs.update({
            "source": job.source.prim_path,
            "targets": [t.prim_path for t in job.targets],
            "up_axis": job.up_axis, "meters_per_unit": job.meters_per_unit,
            "job_prim": job.job_prim,
            "source_shapes": [b.name for b in job.source.blend_shapes],
        })
        _strict_inputs(report, cfg)
        ctx = RunContext(cfg, report, progress or _noop, out, front=front,
                         overrides=dict(overrides or {}))
        if out is not None:
            try:
                out.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise AuthoringError(f"cannot create the output folder ({exc.strerror}); "
                                     "choose another -o OUTDIR", prim=str(out)) from None
        stages(job, ctx)
        report.timings["total"] = time.perf_counter() - t0
        return _finish(report, ctx)
    except FaceDTError as exc:
        report.error = exc.to_dict()
        report.exit_code = exc.exit_code
        report.timings["total"] = time.perf_counter() - t0
        exc.report = report
        if out is not None:
            _write_failure_review(exc, report, out)
            _write_failure_report(report, out)
        raise


def _write_failure_report(report: Report, out: Path) -> None:
    """Best effort: a refused run still leaves report.json where it can."""
    try:
        if not out.is_dir():
            out.mkdir(parents=True, exist_ok=True)
        report.write(str(out / "report.json"))
    except OSError:
        log.warning("could not write %s", out / "report.json")


def _process_stages(job: Job, ctx: RunContext) -> None:
    """landmarks -> transfer per target -> author -> verify -> validate -> review."""
    from facedt_usd.usd.author import write_outputs
    from facedt_usd.usd.check import OUTPUT_RULES, verify_outputs

    cfg, report, out = ctx.config, ctx.report, ctx.outdir
    welded, welds = _welded(job)
    _welded_overrides(ctx, job, welds)
    faces = prepare_faces(welded, ctx)
    results = []
    for i, tgt in enumerate(faces[1:]):
        ctx.step("transfer", i, len(faces) - 1, tgt.input.prim_path)
        res = transfer_target(welded, ctx, faces[0], tgt)
        results.append(unweld_result(res, welds[i + 1], welds[0]))
    ctx.step("transfer", len(faces) - 1, len(faces) - 1, "")
    # faces made of several prims: one result per part mesh, in its own local space
    whole = results
    results = [r for res, tgt in zip(results, job.targets)
               for r in (split_result(res, tgt) if tgt.parts else [res])]
    ctx.step("author", 0, 1, "")
    with report.timed("author"):
        paths = write_outputs(job, results, str(out), _provenance(job.stage_path, cfg, job))
    report.outputs.update({k: str(v) for k, v in paths.items()})
    ctx.step("author", 1, 1, str(paths["wrapper"]))
    if cfg.output.verify:
        with report.timed("verify"):
            # tolerance relative to the smallest target (local units)
            tol = min(cfg.output.verify_tolerance * f.mesh.face_size / f.frame.scale
                      for f in faces[1:])
            report.outputs["verify"] = verify_outputs(paths["wrapper"], results, tol)
    with report.timed("validate"):
        counts = {}
        for key in ("wrapper", "delta"):
            problems = OUTPUT_RULES.run(str(paths[key]))
            counts[key] = len(problems)
            for p in problems:
                report.add(p.severity, p.prim, p.message, "validate")
        report.outputs["validation_errors"] = counts
    if cfg.output.review:
        with report.timed("review"):
            _write_reviews(faces, ctx, whole)


def _welded(job: Job) -> tuple[Job, list]:
    """The job the solve runs on (collapsed edges and the targets' unwelded seams welded,
    zero-area triangles left out: :mod:`facedt_usd.weld`), and per face (source first) the
    map back (None when the face is unchanged)."""
    src = weld_face(job.source)
    tgts = [weld_face(t, seams=True) for t in job.targets]
    welded = replace(job, source=src[0], targets=tuple(t[0] for t in tgts))
    return welded, [src[1]] + [t[1] for t in tgts]


def _welded_overrides(ctx: RunContext, job: Job, welds: list) -> None:
    """Landmark ids given for a welded face, renumbered onto its welded vertices."""
    for face, weld in zip((job.source, *job.targets), welds):
        if weld is not None and face.prim_path in ctx.overrides:
            ids = np.asarray(ctx.overrides[face.prim_path], dtype=np.float64).astype(np.int64)
            ctx.overrides[face.prim_path] = weld_ids(ids, weld)


def _landmarks_stages(job: Job, ctx: RunContext) -> None:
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
    with report.timed("author"):
        paths = write_landmarks_only(job, ids, str(ctx.outdir),
                                     _provenance(job.stage_path, ctx.config, job))
    report.outputs.update({k: str(v) for k, v in paths.items()})
    with report.timed("review"):
        _write_reviews(faces, ctx)


def _validate_stages(job: Job, ctx: RunContext) -> None:
    """Per-face figures of a job the input rules accepted (nothing is written)."""
    for face in (job.source, *job.targets):
        m = FaceMesh(face.points, face.face_vertex_counts, face.face_vertex_indices,
                     name=face.prim_path)
        ctx.report.faces[face.prim_path] = {
            "points": m.n_points, "triangles": int(len(m.triangles)),
            "components": int(m.components.max() + 1),
            "boundary_loops": len(m.boundary_loops),
            "blend_shapes": [b.name for b in face.blend_shapes],
            "landmark_override": face.landmarks is not None,
        }


def process(path: str, outdir: str, *, source: str | None = None,
            targets: list[str] | None = None, options: dict | None = None,
            front=None, landmarks_json: str | None = None, strict: bool | None = None,
            progress: Progress | None = None) -> Report:
    """Run the whole transfer on a shot.

    Parameters
    ----------
    path : str
        Input stage (``.usda``/``.usdc``/``.usdz``); never written.
    outdir : str
        Output folder: ``<stem>.facedt.usda`` (wrapper), ``<stem>.facedt.usdc`` (delta layer),
        ``review/``, ``report.json``.
    source, targets : prim paths overriding the job prim.
    options : ``{"stage.option": value}`` overrides (see :mod:`facedt_usd.config`).
    front : direction the faces look towards in world space (``"+Z"``, ``"-Y"``...).
    landmarks_json : file ``{"/prim/path": [68 vertex ids]}`` used instead of detection.
    strict : promote warnings to a StrictError.
    progress : callback ``progress(stage, done, total, message)``.

    Every input rule (:mod:`facedt_usd.checks`) runs first; the first error is raised, with
    every finding in the report.
    """
    return _run("process", path, outdir, _process_stages, source=source, targets=targets,
                options=options, strict=strict, progress=progress, front=front,
                landmarks_json=landmarks_json)


def landmarks(path: str, outdir: str, *, source: str | None = None,
              targets: list[str] | None = None, options: dict | None = None, front=None,
              landmarks_json: str | None = None, strict: bool | None = None,
              progress: Progress | None = None) -> Report:
    """Detect landmarks on every face; write review images and the landmark primvars only."""
    return _run("landmarks", path, outdir, _landmarks_stages, source=source, targets=targets,
                options=options, strict=strict, progress=progress, front=front,
                landmarks_json=landmarks_json)


def validate(path: str, *, source: str | None = None, targets: list[str] | None = None,
             options: dict | None = None, strict: bool | None = None,
             landmarks_json: str | None = None) -> Report:
    """Run every input rule ``process`` runs before its solve (the SkelRoot check of the
    targets included) and report every finding at once; nothing is written.

    Raises the first error's FaceDTError (exit code) with the full report as ``exc.report``.
    """
    return _run("validate", path, None, _validate_stages, source=source, targets=targets,
                options=options, strict=strict, landmarks_json=landmarks_json)
