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

import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import facedt_usd.usd  # noqa: F401  (registers the USD schema before any stage is opened)
from facedt_usd import __version__
from facedt_usd.config import Config
from facedt_usd.errors import FaceDTError, JobError, StrictError, UsageError
from facedt_usd.frame import CanonicalFrame, canonical_frame
from facedt_usd.job import FaceInput, Inbetween, Job, ShapeResult, TargetResult
from facedt_usd.mesh import FaceMesh, vertex_normals
from facedt_usd.parts import split_ids, split_result
from facedt_usd.report import Report

log = logging.getLogger(__name__)

__all__ = ["process", "landmarks", "validate", "Progress"]

Progress = Callable[[str, int, int, str], None]
"""progress(stage, done, total, message): called as long stages advance."""

POINT_CACHE_CHUNK = 64


@dataclass
class _Face:
    """A face prepared for the pipeline (all arrays in its canonical frame)."""

    input: FaceInput
    mesh: FaceMesh          # canonical points
    frame: CanonicalFrame
    landmarks: object       # LandmarkResult
    review_name: str


def _noop(stage: str, done: int, total: int, message: str = "") -> None:
    pass


def _config(job: Job, options: dict | None, strict: bool | None) -> Config:
    cfg = Config.from_dict(job.options)
    cfg = Config.from_dict(options or {}, base=cfg)
    if strict is not None:
        cfg = Config.from_dict({"strict": strict}, base=cfg)
    return cfg


def _file_hash(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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


def _review_names(faces: list[FaceInput]) -> list[str]:
    names = [f.name for f in faces]
    out = []
    for f, n in zip(faces, names):
        out.append(n if names.count(n) == 1 else f.prim_path.strip("/").replace("/", "_"))
    return out


def _prepare_faces(job: Job, cfg: Config, overrides: dict, front, report: Report,
                   progress: Progress) -> list[_Face]:
    from facedt_usd.landmarks.detector import get_detector
    from facedt_usd.landmarks.locate import locate_landmarks

    detector = None
    faces = [job.source, *job.targets]
    names = _review_names(faces)
    out = []
    for i, (face, rname) in enumerate(zip(faces, names)):
        progress("landmarks", i, len(faces), face.prim_path)
        with report.timed("mesh"):
            local = FaceMesh(face.points, face.face_vertex_counts, face.face_vertex_indices,
                             name=face.prim_path)
            frame = canonical_frame(face.points, face.local_to_world, job.up_axis,
                                    front if front is not None else job.front,
                                    mask=local.used_vertices, name=face.prim_path)
            mesh = local.with_points(frame.to_canonical(face.points))
        override = overrides.get(face.prim_path, face.landmarks)
        if override is not None:
            override = np.asarray(override, dtype=np.int64)
            bad = (override >= mesh.n_points) | (override < -1)
            if override.shape != (68,) or bad.any():
                raise UsageError(
                    f"landmark override must be 68 vertex ids in [-1, {mesh.n_points - 1}]",
                    prim=face.prim_path)
        elif detector is None:
            detector = get_detector(cfg.landmarks.detector, cfg.landmarks.model)
        with report.timed("landmarks"):
            lm = locate_landmarks(mesh, mesh.points, detector, cfg.landmarks, cfg.render,
                                  override_ids=override,
                                  try_orientations=bool(cfg.landmarks.try_orientations))
        rot = lm.details.get("view_rotation")
        if rot is not None and not np.allclose(rot, np.eye(3)):
            # the face was found in another view: make that view the canonical front
            r = np.asarray(rot, dtype=np.float64)
            m = frame.matrix.copy()
            m[:3, :3] = m[:3, :3] @ r
            m[3, :3] = m[3, :3] @ r
            frame = CanonicalFrame(matrix=m, scale=frame.scale)
            mesh = local.with_points(frame.to_canonical(face.points))
            report.add("info", face.prim_path,
                       f"face found in view {lm.view}; that view is used as the front",
                       "landmarks")
        for region, reason in lm.details.get("correction", {}).items():
            if not str(reason).startswith("corrected"):
                report.add("warning", face.prim_path, f"{region} landmarks {reason}",
                           "landmarks")
        report.faces[face.prim_path] = {
            "role": "source" if i == 0 else "target",
            "points": mesh.n_points,
            "triangles": int(len(mesh.triangles)),
            "review": rname,
            "view": lm.view,
            "confidence": float(lm.confidence),
            "detected_2d": lm.detected,
            "refined_2d": lm.refined,
            "moved": np.flatnonzero(lm.moved),
            "corrected": np.flatnonzero(lm.corrected),
            "used": np.flatnonzero(lm.used),
            "vertex_ids": lm.vertex_ids,
            "override": override is not None,
            "correction": lm.details.get("correction", {}),
            "views_tried": lm.details.get("views_tried", []),
        }
        out.append(_Face(face, mesh, frame, lm, rname))
    progress("landmarks", len(faces), len(faces), "")
    return out


def _shape_batch(source: FaceInput):
    """Flatten shapes and inbetweens into one (s, n, 3) batch of local offsets.

    Returns the batch and, per shape, the row of its full-weight offsets and of each inbetween.
    """
    rows, layout = [], []
    for bs in source.blend_shapes:
        entry = {"shape": bs, "row": len(rows), "inbetweens": []}
        rows.append(bs.offsets)
        for ib in bs.inbetweens:
            entry["inbetweens"].append((ib, len(rows)))
            rows.append(ib.offsets)
        layout.append(entry)
    batch = np.asarray(rows, dtype=np.float64).reshape(len(rows), source.points.shape[0], 3)
    return batch, layout


def _normal_offsets(target_local: FaceMesh, offsets: np.ndarray) -> np.ndarray:
    """(n, 3) normal offsets of a target shape: normals(neutral + offsets) - normals(neutral)."""
    base = vertex_normals(target_local.points, target_local.triangles)
    return vertex_normals(target_local.points + offsets, target_local.triangles) - base


def _drop_duplicate_pairs(use: np.ndarray, s_ids: np.ndarray, t_ids: np.ndarray, prim: str,
                          report: Report) -> np.ndarray:
    """(68,) bool: ``use`` without landmarks whose source or target vertex an earlier landmark
    already took (a coarse mesh can put two landmarks on one vertex)."""
    use = use.copy()
    seen_s, seen_t, dropped = set(), set(), []
    for k in np.flatnonzero(use):
        if int(s_ids[k]) in seen_s or int(t_ids[k]) in seen_t:
            use[k] = False
            dropped.append(int(k))
        seen_s.add(int(s_ids[k]))
        seen_t.add(int(t_ids[k]))
    if dropped:
        report.add("info", prim, f"landmarks {dropped} share a vertex with another landmark on "
                   "the source or the target and are not used as markers", "correspondence")
    return use


def _name_pieces(pieces: list, source: FaceInput, target: FaceInput) -> list:
    """Add the prim each piece comes from (faces made of several prims) to the piece report."""

    def prim_of(face: FaceInput, label):
        if not face.parts or not str(label).startswith("component@"):
            return face.prim_path
        v = int(str(label).split("@", 1)[1])
        for path, start, count, _ in face.parts:
            if start <= v < start + count:
                return path
        return face.prim_path

    out = []
    for p in pieces:
        q = dict(p)
        q["prim"] = prim_of(target, p.get("piece"))
        if "source_piece" in p:
            q["source_prim"] = prim_of(source, p["source_piece"])
        out.append(q)
    return out


def _transfer_target(job: Job, cfg: Config, src: _Face, tgt: _Face, report: Report,
                     progress: Progress) -> TargetResult:
    from facedt_usd.correspondence import align_similarity
    from facedt_usd.pieces import transfer_shapes

    s_ids, t_ids = src.landmarks.vertex_ids, tgt.landmarks.vertex_ids
    use = src.landmarks.used & tgt.landmarks.used & (s_ids >= 0) & (t_ids >= 0)
    use = _drop_duplicate_pairs(use, s_ids, t_ids, tgt.input.prim_path, report)
    if use.sum() < 6:
        from facedt_usd.errors import CorrespondenceError
        raise CorrespondenceError(
            f"only {int(use.sum())} landmark pairs are usable (need 6); check the review images "
            "or give landmark ids", prim=tgt.input.prim_path)
    align = align_similarity(src.mesh.points[s_ids[use]], tgt.mesh.points[t_ids[use]])
    src_pts = src.mesh.points @ align[:3, :3] + align[3, :3]
    src_mesh = src.mesh.with_points(src_pts)
    lin = src.frame.matrix[:3, :3] @ align[:3, :3]

    shapes_in = job.source.blend_shapes
    cache = job.source.time_samples
    batch, layout = _shape_batch(job.source) if shapes_in else (np.zeros((0,) + src_pts.shape),
                                                               [])
    n_shape_rows = len(batch)
    frames = None
    if cache is not None:
        times, pts = cache
        frames = np.asarray(pts, dtype=np.float64) - job.source.points[None]
        batch = np.concatenate([batch, frames], axis=0)
    if len(batch) == 0:
        raise JobError("the source has neither blend shapes nor animated points",
                       prim=job.source.prim_path)

    def relay(stage, done, total, message=""):
        progress(stage, done, total, message or tgt.input.prim_path)

    with report.timed("transfer"):
        out = transfer_shapes(
            src_mesh, tgt.mesh, s_ids[use], t_ids[use], batch @ lin,
            cfg.correspondence, solver=cfg.transfer.solver,
            sparse_tolerance=cfg.transfer.sparse_tolerance, progress=relay)
    inv = np.linalg.inv(tgt.frame.matrix[:3, :3])
    local_off = out.target_offsets @ inv  # (s, nt, 3) target local offsets
    tol = cfg.transfer.sparse_tolerance * FaceMesh(
        tgt.input.points, tgt.input.face_vertex_counts, tgt.input.face_vertex_indices,
        tgt.input.prim_path).face_size
    local_off[np.linalg.norm(local_off, axis=2) <= tol] = 0.0

    tgt_local = tgt.mesh.with_points(tgt.input.points)
    to_world = tgt.input.local_to_world[:3, :3]
    mm = 1000.0 * job.meters_per_unit
    solve_times = list(out.timings.get("solve_s_per_shape", []))
    shapes, per_shape = [], {}
    for entry in layout:
        bs = entry["shape"]
        off = local_off[entry["row"]]
        nrm = _normal_offsets(tgt_local, off) if bs.normal_offsets is not None else None
        inbs = []
        for ib, row in entry["inbetweens"]:
            ioff = local_off[row]
            inrm = (_normal_offsets(tgt_local, ioff)
                    if ib.normal_offsets is not None else None)
            inbs.append(Inbetween(ib.name, ib.weight, ioff, inrm))
        shapes.append(ShapeResult(bs.name, off, tuple(inbs), nrm))
        disp = np.linalg.norm(off @ to_world, axis=1)
        per_shape[bs.name] = {
            "max_displacement_mm": float(disp.max() * mm) if disp.size else 0.0,
            "moving_points": int((disp > 0).sum()),
            "inbetweens": len(inbs),
            "solve_s": (float(solve_times[entry["row"]])
                        if entry["row"] < len(solve_times) else None),
        }
    time_samples = None
    if frames is not None:
        times = np.asarray(cache[0], dtype=np.float64)
        time_samples = (times, tgt.input.points[None] + local_off[n_shape_rows:])

    corr = out.correspondence
    report.targets[tgt.input.prim_path] = {
        "source": job.source.prim_path,
        "landmark_pairs": int(use.sum()),
        "alignment_scale": float(np.cbrt(abs(np.linalg.det(align[:3, :3])))),
        "correspondence": {**corr.stats, **{k: v for k, v in corr.timings.items()}},
        "pieces": _name_pieces(out.pieces, job.source, tgt.input),
        "timings": {k: v for k, v in out.timings.items() if k != "solve_s_per_shape"},
        "shapes": per_shape,
        "frames": 0 if frames is None else int(len(frames)),
    }
    t_lm = tgt.landmarks.vertex_ids.copy()
    s_lm = src.landmarks.vertex_ids.copy()
    t_lm[~tgt.landmarks.used] = -1
    s_lm[~src.landmarks.used] = -1
    dist = corr.closest_distance / tgt.frame.scale
    return TargetResult(
        prim_path=tgt.input.prim_path, shapes=tuple(shapes), landmarks=t_lm,
        source_landmarks=s_lm, source_prim=job.source.prim_path,
        closest_source_vertex=corr.closest_source_vertex.astype(np.int64),
        correspondence_distance=dist.astype(np.float32), time_samples=time_samples)


def _write_reviews(faces: list[_Face], outdir: Path, report: Report,
                   progress: Progress = _noop) -> None:
    from facedt_usd.review import write_contact_sheet, write_face_review

    folder = outdir / "review"
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(faces):
        progress("review", i, len(faces), f.input.prim_path)
        exr = folder / f"{f.review_name}.exr"
        png = folder / f"{f.review_name}.png"
        write_face_review(str(exr), str(png), f.landmarks, title=f.input.prim_path,
                          metadata={"facedt:prim": f.input.prim_path,
                                    "facedt:version": __version__})
        report.faces[f.input.prim_path]["review_exr"] = str(exr)
        report.faces[f.input.prim_path]["review_png"] = str(png)
    sheet = folder / "contact_sheet.png"
    write_contact_sheet(str(sheet), [(f.input.prim_path, str(folder / f"{f.review_name}.png"))
                                     for f in faces])
    report.outputs["contact_sheet"] = str(sheet)
    progress("review", len(faces), len(faces), "")


def _provenance(path: str, cfg: Config, job: Job) -> dict:
    return {
        "tool": "facedt-usd",
        "version": __version__,
        "input": os.path.basename(path),
        "input_sha256": _file_hash(path),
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
            out.mkdir(parents=True, exist_ok=True)
        with report.timed("read"):
            job = read_job(str(path), source=source, targets=list(targets) if targets else None)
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

        faces = _prepare_faces(job, cfg, overrides, front, report, progress)
        results = []
        for i, tgt in enumerate(faces[1:]):
            progress("transfer", i, len(faces) - 1, tgt.input.prim_path)
            results.append(_transfer_target(job, cfg, faces[0], tgt, report, progress))
        progress("transfer", len(faces) - 1, len(faces) - 1, "")
        # faces made of several prims: one result per part mesh, in its own local space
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
                _write_reviews(faces, out, report, progress)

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

        faces = _prepare_faces(job, cfg, overrides, front, report, progress)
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
            _write_reviews(faces, out, report, progress)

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
