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
from pathlib import Path

import numpy as np

import facedt_usd.usd  # noqa: F401  (registers the USD schema before any stage is opened)
from facedt_usd import __version__
from facedt_usd.config import Config
from facedt_usd.errors import AuthoringError, FaceDTError, StrictError, UsageError
from facedt_usd.job import Job
from facedt_usd.mesh import FaceMesh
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
    out = {}
    for prim, ids in data.items():
        arr = np.asarray(ids)
        if arr.shape != (68,) or not np.issubdtype(arr.dtype, np.integer):
            raise UsageError(f"entry {prim!r} must be a list of 68 integers (-1 for unused)",
                             prim=str(path))
        out[str(prim)] = arr.astype(np.int64)
    return out


def _write_reviews(faces: list[PreparedFace], outdir: Path, report: Report, cfg: Config,
                   meters_per_unit: float, results=(), progress: Progress = _noop) -> None:
    from facedt_usd.review import write_run_review

    write_run_review(outdir / "review", faces, list(results), report, cfg,
                     1000.0 * meters_per_unit, metadata={"facedt:version": __version__},
                     progress=progress)


def _write_failure_review(out: Path, exc: FaceDTError, report: Report, cfg) -> None:
    """The refused face's image and page (a LandmarkError that carries its best view)."""
    if getattr(exc, "review", None) is None:
        return
    from facedt_usd.review import write_failure_review

    try:
        write_failure_review(out / "review", exc, report,
                             cfg.landmarks.min_confidence if cfg is not None else None)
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


def _finish(report: Report, cfg: Config | None, outdir: Path) -> Report:
    if cfg is not None and cfg.strict:
        warn = report.warnings()
        if warn:
            raise StrictError(f"{len(warn)} finding(s) under --strict; first: {warn[0]}")
    report.write(str(outdir / "report.json"))
    return report


def _run(command: str, path: str, outdir: str, body, *, source=None, targets=None,
         options=None, strict=None, progress=None, read_only=False) -> Report:
    from facedt_usd.usd.read import read_job

    progress = progress or _noop
    out = Path(outdir)
    report = Report(command=command)
    report.inputs = {"stage": str(path), "source": source, "targets": list(targets or [])}
    cfg = None
    t0 = time.perf_counter()
    try:
        if not read_only:
            try:
                out.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise AuthoringError(f"cannot create the output folder ({exc.strerror}); choose "
                                     "another -o OUTDIR", prim=str(out)) from None
        with report.timed("read"):
            job = read_job(str(path), source=source, targets=list(targets) if targets else None,
                           authoring=command == "process")
        cfg = _config(job, options, strict)
        report.config = cfg.to_dict()
        report.inputs.update({
            "source": job.source.prim_path,
            "targets": [t.prim_path for t in job.targets],
            "up_axis": job.up_axis, "meters_per_unit": job.meters_per_unit,
            "job_prim": job.job_prim,
            "source_shapes": [b.name for b in job.source.blend_shapes],
        })
        body(job, cfg, report, out, progress)
        report.timings["total"] = time.perf_counter() - t0
        if read_only:
            if cfg.strict and report.warnings():
                raise StrictError(f"{len(report.warnings())} finding(s) under --strict")
            return report
        return _finish(report, cfg, out)
    except FaceDTError as exc:
        report.error = exc.to_dict()
        report.exit_code = exc.exit_code
        report.timings["total"] = time.perf_counter() - t0
        if not read_only and (cfg is None or cfg.output.review):
            _write_failure_review(out, exc, report, cfg)
        if not read_only:
            try:
                report.write(str(out / "report.json"))
            except OSError:
                log.warning("could not write %s", out / "report.json")
        raise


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
    """
    overrides = _read_landmarks_json(landmarks_json)

    def body(job, cfg, report, out, progress):
        from facedt_usd.usd.author import write_outputs
        from facedt_usd.usd.check import validate as validate_layer
        from facedt_usd.usd.check import verify_outputs

        faces = prepare_faces(job, cfg, overrides, front, report, progress)
        results = []
        for i, tgt in enumerate(faces[1:]):
            progress("transfer", i, len(faces) - 1, tgt.input.prim_path)
            results.append(transfer_target(job, cfg, faces[0], tgt, report, progress))
        progress("transfer", len(faces) - 1, len(faces) - 1, "")
        # faces made of several prims: one result per part mesh, in its own local space
        whole = results
        results = [r for res, tgt in zip(results, job.targets)
                   for r in (split_result(res, tgt) if tgt.parts else [res])]
        progress("author", 0, 1, "")
        with report.timed("author"):
            paths = write_outputs(job, results, str(out), _provenance(job.stage_path, cfg, job))
        report.outputs.update({k: str(v) for k, v in paths.items()})
        progress("author", 1, 1, str(paths["wrapper"]))
        if cfg.output.verify:
            with report.timed("verify"):
                # tolerance relative to the smallest target (local units)
                tol = min(cfg.output.verify_tolerance * f.mesh.face_size / f.frame.scale
                          for f in faces[1:])
                report.outputs["verify"] = verify_outputs(paths["wrapper"], results, tol)
        with report.timed("validate"):
            counts = {}
            for key in ("wrapper", "delta"):
                errors = validate_layer(str(paths[key]))
                counts[key] = len(errors)
                for e in errors:
                    report.add("warning", str(paths[key]), f"UsdValidation: {e}", "validate")
            report.outputs["validation_errors"] = counts
        if cfg.output.review:
            with report.timed("review"):
                _write_reviews(faces, out, report, cfg, job.meters_per_unit, whole, progress)

    return _run("process", path, outdir, body, source=source, targets=targets,
                options=options, strict=strict, progress=progress)


def landmarks(path: str, outdir: str, *, source: str | None = None,
              targets: list[str] | None = None, options: dict | None = None, front=None,
              landmarks_json: str | None = None, strict: bool | None = None,
              progress: Progress | None = None) -> Report:
    """Detect landmarks on every face; write review images and the landmark primvars only."""
    overrides = _read_landmarks_json(landmarks_json)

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
        with report.timed("author"):
            paths = write_landmarks_only(job, ids, str(out),
                                         _provenance(job.stage_path, cfg, job))
        report.outputs.update({k: str(v) for k, v in paths.items()})
        with report.timed("review"):
            _write_reviews(faces, out, report, cfg, job.meters_per_unit, (), progress)

    return _run("landmarks", path, outdir, body, source=source, targets=targets,
                options=options, strict=strict, progress=progress)


def validate(path: str, *, source: str | None = None, targets: list[str] | None = None,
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

    return _run("validate", path, "", body, source=source, targets=targets, options=options,
                strict=strict, read_only=True)
