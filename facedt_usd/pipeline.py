"""The core pipeline stages between reading and authoring (no pxr, no OpenImageIO).

:func:`prepare_faces` puts every face in its canonical frame and lands its landmarks;
:func:`transfer_target` aligns the source onto one target, runs the correspondence and the
transfer of every shape, inbetween and point-cache frame, and returns the
:class:`~facedt_usd.job.TargetResult` the USD layer authors. Both take the run's
:class:`RunContext` (config, report, progress, cancel, output folder, landmark overrides): they
fill its report and call :meth:`RunContext.step` as they advance.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from facedt_usd.checks.job import face_seeds
from facedt_usd.config import Config
from facedt_usd.errors import CorrespondenceError, JobError
from facedt_usd.frame import CanonicalFrame, canonical_frame, frontal_turn, turned
from facedt_usd.geometry import first_unique_pairs, vertex_normals
from facedt_usd.job import FaceInput, Inbetween, Job, ShapeResult, TargetResult
from facedt_usd.landmarks.detector import get_detector
from facedt_usd.landmarks.ids import LandmarkIds
from facedt_usd.landmarks.locate import locate_landmarks
from facedt_usd.landmarks.seeds import Seeds
from facedt_usd.mesh import FaceMesh, row_norms
from facedt_usd.report import Report
from facedt_usd.transfer import align_similarity, transfer_shapes

log = logging.getLogger(__name__)

__all__ = ["RunContext", "PreparedFace", "prepare_faces", "transfer_target", "review_names",
           "Progress"]

Progress = Callable[[str, int, int, str], None]
"""progress(stage, done, total, message): called as long stages advance."""


def _no_progress(stage: str, done: int, total: int, message: str = "") -> None:
    pass


@dataclass
class RunContext:
    """One run's state, passed through every stage.

    config : the resolved Config
    report : the run's Report (findings, per-face and per-target figures, timings)
    progress : ``progress(stage, done, total, message)``
    outdir : the output folder (None for ``validate``)
    cancel : called at every step; raises to stop the run (None: never)
    front : world direction the faces look towards, or None for the job's / stage's default
    overrides : {prim path: 68 landmark ids} used instead of detection (checked by the
        ``landmark-overrides`` rule)
    seeds : {prim path: Seeds} seed points that start the detector (checked by the
        ``landmark-seeds`` rule; vertex ids of the face as the pipeline sees it); a face not
        named here uses its ``primvars:facedt:seeds``, if any
    """

    config: Config
    report: Report
    progress: Progress = _no_progress
    outdir: Path | None = None
    cancel: Callable[[], None] | None = None
    front: object = None
    overrides: dict = field(default_factory=dict)
    seeds: dict = field(default_factory=dict)

    def step(self, stage: str, done: int, total: int, message: str = "") -> None:
        """Report progress, then give ``cancel`` its chance to stop the run."""
        self.progress(stage, done, total, message)
        if self.cancel is not None:
            self.cancel()


@dataclass
class PreparedFace:
    """A face prepared for the pipeline (all arrays in its canonical frame)."""

    input: FaceInput
    mesh: FaceMesh          # canonical points
    frame: CanonicalFrame
    landmarks: object       # LandmarkResult
    review_name: str


_DETECTORS: dict = {}  # the built-in detector per (model file state, config): see _detector


def _detector(cfg: Config):
    """The run's landmark detector. The built-in ``sdm`` (stateless between calls) is loaded
    once per process and model file state (path, size, modification time) and reused by later
    runs in the same process (an API caller running many shots: 0.1-0.2 s a run saved);
    other detectors (plugins, which may hold state) are made afresh for every run."""
    lc = cfg.landmarks
    if lc.detector != "sdm":
        return get_detector(lc.detector, lc.model, lc)
    from facedt_usd.landmarks.sdm import DEFAULT_MODEL

    path = Path(lc.model) if lc.model else DEFAULT_MODEL
    try:
        st = path.stat()
        state = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    except OSError:  # missing: get_detector raises the error that names it
        return get_detector(lc.detector, lc.model, lc)
    key = (state, lc)
    try:
        hash(key)
    except TypeError:  # a config value that cannot be a key: no reuse
        return get_detector(lc.detector, lc.model, lc)
    if key not in _DETECTORS:
        _DETECTORS.clear()  # one model held at a time
        _DETECTORS[key] = get_detector(lc.detector, lc.model, lc)
    return _DETECTORS[key]


def review_names(faces: list[FaceInput]) -> list[str]:
    """File stem of each face's review images: its prim name, or its whole path (``/`` → ``_``)
    where two faces share a name."""
    names = [f.name for f in faces]
    out = []
    for f, n in zip(faces, names):
        out.append(n if names.count(n) == 1 else f.prim_path.strip("/").replace("/", "_"))
    return out


def _override_ids(ctx: RunContext, face: FaceInput) -> np.ndarray | None:
    """(68,) int64 landmark ids given for ``face`` (the run's overrides, else the mesh's own
    ``primvars:facedt:landmarks``), or None to detect them."""
    if face.prim_path in ctx.overrides:
        return LandmarkIds.parse(ctx.overrides[face.prim_path], len(face.points),
                                 face.prim_path, "landmark overrides").ids
    return None if face.landmarks is None else np.asarray(face.landmarks, dtype=np.int64)


def _face_seeds(ctx: RunContext, face: FaceInput) -> Seeds | None:
    """The seeds of ``face``: the run's (``ctx.seeds``), else its ``primvars:facedt:seeds``."""
    if face.prim_path in ctx.seeds:
        return ctx.seeds[face.prim_path]
    return face_seeds(face, {})


def _squared_up(report, face, frame, mesh, lm, lcfg):
    """(frame, mesh) turned about the up axis so the face looks along +Z, when its landmarks
    say it is turned by more than ``frontal_turn_min_deg`` (:func:`frontal_turn`)."""
    ids = np.where(np.asarray(lm.used, dtype=bool), lm.vertex_ids, -1)
    turn = frontal_turn(mesh.points, ids)
    if turn is None or abs(turn[0]) <= lcfg.frontal_turn_min_deg:
        return frame, mesh
    frame = turned(frame, turn[1])
    report.add("info", face.prim_path, f"the face is turned {turn[0]:+.1f} deg about the up "
               "axis (eye line against the camera's); the transfer squares it up (the "
               "landmarks and the review images keep the view it was found in)", "landmarks")
    # from ``mesh``: the pieces, edges and loops the landmark step found on it go along
    return frame, mesh.with_points(frame.to_canonical(face.points))


def prepare_faces(job: Job, ctx: RunContext) -> list[PreparedFace]:
    """Source first, then every target: mesh, canonical frame, landmarks.

    Landmarks come from ``ctx.overrides``, else the mesh's own ``primvars:facedt:landmarks``,
    else the detector, started from the face's seeds when it has some (``ctx.seeds``, else
    ``primvars:facedt:seeds``; ids win over seeds).

    Raises MeshError, LandmarkIdsError (bad override), LandmarkError (no face found).
    """

    cfg, report = ctx.config, ctx.report
    front = ctx.front
    detector = None
    faces = [job.source, *job.targets]
    names = review_names(faces)
    out = []
    for i, (face, rname) in enumerate(zip(faces, names)):
        ctx.step("landmarks", i, len(faces), face.prim_path)
        with report.timed("mesh"):
            local = FaceMesh(face.points, face.face_vertex_counts, face.face_vertex_indices,
                             name=face.prim_path)
            frame = canonical_frame(face.points, face.local_to_world, job.up_axis,
                                    front if front is not None else job.front,
                                    mask=local.used_vertices, name=face.prim_path)
            mesh = local.with_points(frame.to_canonical(face.points))
        override = _override_ids(ctx, face)
        seeds = _face_seeds(ctx, face) if override is None else None
        if override is None and detector is None:
            detector = _detector(cfg)
        with report.timed("landmarks"):
            lm = locate_landmarks(mesh, mesh.points, detector, cfg.landmarks, cfg.render,
                                  override_ids=override,
                                  try_orientations=bool(cfg.landmarks.try_orientations),
                                  seeds=seeds)
        rot = lm.view_rotation
        if not np.allclose(rot, np.eye(3)):
            # the face was found in another view: make that view the canonical front
            frame = turned(frame, rot)
            mesh = mesh.with_points(frame.to_canonical(face.points))  # its topology's caches
            report.add("info", face.prim_path,
                       f"face found in view {lm.view}; that view is used as the front",
                       "landmarks")
        frame, mesh = _squared_up(report, face, frame, mesh, lm, cfg.landmarks)
        for region, reason in lm.correction.items():
            if not str(reason).startswith("corrected"):
                report.add("warning", face.prim_path, f"{region} landmarks {reason}",
                           "landmarks")
        if lm.worn.size:
            _report_worn(report, face, mesh, lm.worn)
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
            "seeded": [] if seeds is None else list(seeds.ids),
            "correction": lm.correction,
            "views_tried": lm.views_tried,
            "moved_onto_skin": lm.moved_onto_skin,
            "worn_points": int(lm.worn.size),
            "meters_per_unit": face.meters_per_unit,
            # the detector's own figures (timings stay in "timings")
            "detector": ({"name": getattr(detector, "name", type(detector).__name__),
                          **{k: v for k, v in lm.detector_figures.items()
                             if k != "ms"}} if override is None else None),
        }
        out.append(PreparedFace(face, mesh, frame, lm, rname))
    ctx.step("landmarks", len(faces), len(faces), "")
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


def _row_names(layout, n_rows: int) -> list:
    """(shape name, weight) per row of the batch: 1 for a shape, an inbetween's weight, (None,
    0) for a point-cache frame (the transfer's seal pairs pair full shapes by these names)."""
    names = [(None, 0.0)] * n_rows
    for entry in layout:
        names[entry["row"]] = (entry["shape"].name, 1.0)
        for ib, row in entry["inbetweens"]:
            names[row] = (entry["shape"].name, float(ib.weight))
    return names


def _report_seals(report: Report, prim: str, seals) -> None:
    """The target's seal pairs (their self-check) into the report; warnings as findings."""
    if seals is None:
        return
    report.targets[prim]["seals"] = seals
    for seal in seals:
        for w in seal["warnings"]:
            report.add("warning", prim, f"seal {seal['opening']} + {seal['closing']}: {w}",
                       "transfer")


def _normal_offsets(target_local: FaceMesh, offsets: np.ndarray) -> np.ndarray:
    """(n, 3) normal offsets of a target shape: normals(neutral + offsets) - normals(neutral)."""
    base = vertex_normals(target_local.points, target_local.triangles)
    return vertex_normals(target_local.points + offsets, target_local.triangles) - base


def _drop_duplicate_pairs(use: np.ndarray, s_ids: np.ndarray, t_ids: np.ndarray, prim: str,
                          report: Report) -> np.ndarray:
    """(68,) bool: ``use`` without landmarks whose source or target vertex an earlier landmark
    already took (a coarse mesh can put two landmarks on one vertex)."""
    keep = first_unique_pairs(s_ids, t_ids, use)
    dropped = np.flatnonzero(use & ~keep).tolist()
    use = keep
    if dropped:
        report.add("info", prim, f"landmarks {dropped} share a vertex with another landmark on "
                   "the source or the target and are not used as markers", "correspondence")
    return use


def _report_contacts(report: Report, prim: str, out, layout) -> None:
    """The seals and the lid paths of a target's transfer ``out`` into the report."""
    _report_seals(report, prim, out.seals)
    for opening, closing in out.unsealed:
        report.add("warning", prim, f"seal {opening} + {closing}: the source seals its lips in "
                   "this pair, but the target's lip margins were not found (see the mouth "
                   "correction in the review): the pair is transferred without its seal and "
                   "may leave the lips open; check the mouth landmarks (give them with "
                   "--landmarks-json if they are wrong; on a raw scan with loose specks round "
                   "the face, delete the loose parts)", "transfer")
    _report_lid_paths(report, prim, out.pieces,
                      [(e["shape"].name, out.checks[e["row"]]) for e in layout]
                      if out.checks is not None else [])


def _report_lid_paths(report: Report, prim: str, pieces: list, checks: list) -> None:
    """A warning per eye whose margins are the skin's path through its landmarks (lids with
    no opening in the mesh: docs/transfer.md "Lids without an opening") when a shape closes
    the source's lids there (``checks``: (shape name, its transfer check) pairs); an eye no
    shape closes needs no warning."""
    margins = next((p.get("margins") or {} for p in pieces if p.get("piece") == "skin"), {})
    for name in sorted(r for r, kind in margins.items() if kind == "landmarks"):
        # a closure is None where the region's gap is nil or a shape does not move it
        closing = [shape for shape, c in checks
                   if ((c.get(name) or {}).get("source_closure") or 0.0) > 0.5]
        if closing:
            report.add("warning", prim, f"{name}: the mesh has no lid opening there (the lids "
                       "are joined to the eye's surface, as on a raw scan): "
                       f"{', '.join(closing[:4])}{' ...' if len(closing) > 4 else ''} close "
                       "the lids along the path through the eye's landmarks and squeeze the "
                       "surface between them; cut the lid openings in the mesh for a clean "
                       "blink (or set transfer.contact_lid_paths=false to leave these lids "
                       "to the deformation gradients alone)", "transfer")


def _name_pieces(pieces: list, source: FaceInput, target: FaceInput) -> list:
    """Add the prim each piece comes from (faces made of several prims) to the piece report,
    and the face subset it lies in (``subset``, a mesh split by material subsets)."""

    def first_vertex(label):  # "component@<first vertex>", None for the skin
        text = str(label)
        return int(text.split("@", 1)[1]) if text.startswith("component@") else None

    def subset_of(face: FaceInput, label):
        v = first_vertex(label)
        name = None if face.subsets is None or v is None else face.subsets[v]
        return None if name is None else str(name)

    def prim_of(face: FaceInput, label):
        v = first_vertex(label)
        if not face.parts or v is None:
            return face.prim_path
        for path, start, count, _ in face.parts:
            if start <= v < start + count:
                return path
        return face.prim_path

    out = []
    for p in pieces:
        q = dict(p)
        q["prim"] = prim_of(target, p.get("piece"))
        sub = subset_of(target, p.get("piece"))
        if sub is not None:
            q["subset"] = sub
        if "source_piece" in p:
            q["source_prim"] = prim_of(source, p["source_piece"])
        out.append(q)
    return out


def _report_worn(report, face: FaceInput, mesh, worn) -> None:
    """An info line naming the pieces worn on ``face`` (``worn`` (k,) their vertex ids)."""
    labels = _part_labels(face)
    pieces = len(np.unique(mesh.components[worn]))
    names = sorted({str(n) for n in labels[worn]}) if labels is not None else []
    report.add("info", face.prim_path,
               f"{pieces} piece(s) of {len(worn)} points touch nothing of the face"
               f"{' (' + ', '.join(names) + ')' if names else ''}: taken as worn (glasses, a "
               "visor): landmarks are lifted through them, the lid margins are looked for "
               "behind them, and they stay still in every shape (landmarks.worn_touch, worn_lying)",
               "landmarks")


def _part_labels(face: FaceInput):
    """(n,) object: the name of the part each vertex belongs to: the face subset it lies in
    where its mesh is split by two or more (a one-mesh export's parts: ``Eyelashes``), else
    the leaf name of the prim it came from; None for a one-prim face without subsets."""
    if not face.parts:
        return face.subsets
    lab = np.full(len(face.points), None, dtype=object)
    for path, start, count, _ in face.parts:
        lab[start:start + count] = str(path).rsplit("/", 1)[-1]
    if face.subsets is not None:
        named = np.array([x is not None for x in face.subsets], dtype=bool)
        lab[named] = face.subsets[named]
    return lab


def _posed_as_source(report, tgt: PreparedFace, align: np.ndarray, min_deg: float):
    """(target, rotation (3, 3) or None): ``tgt`` with its canonical frame turned to the
    source's pose, and the row-vector rotation that turned it, when the rotation of the
    similarity ``align`` ((4, 4) row-vector, source canonical -> target canonical, from their
    landmarks; :func:`align_similarity` gives a proper rotation times a scale) exceeds
    ``min_deg``; else ``(tgt, None)``. The yaw squaring of the landmark step
    (:func:`_squared_up`) reads the eye line alone: a head looking down or tilted stays so, and
    its lids and lips were then seen from above or aslant, the source's from its front."""
    lin = np.asarray(align, dtype=np.float64)[:3, :3]
    det = float(np.linalg.det(lin))
    if not det > 0:
        return tgt, None
    rot = lin / np.cbrt(det)
    angle = float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0))))
    if not angle > min_deg:
        return tgt, None
    pitch = float(np.degrees(np.arctan2(rot[1, 2], rot[2, 2])))
    roll = float(np.degrees(np.arctan2(rot[0, 1], rot[0, 0])))
    report.add("info", tgt.input.prim_path,
               f"the face sits turned {angle:.1f} deg against the source (pitch {pitch:+.1f}, "
               f"roll {roll:+.1f}: a head looking down or up, or tilted); the transfer turns "
               "it to the source's pose (the landmarks and the review images keep the view it "
               "was found in)", "landmarks")
    frame = turned(tgt.frame, rot.T)  # target canonical @ rot.T: the source's pose
    mesh = tgt.mesh.with_points(frame.to_canonical(tgt.input.points))
    return PreparedFace(tgt.input, mesh, frame, tgt.landmarks, tgt.review_name), rot.T


def _aligned(report, src: PreparedFace, tgt: PreparedFace, s_ids, t_ids, min_deg: float):
    """(target, (4, 4) similarity source canonical -> target canonical) from the landmark
    pairs ``s_ids`` / ``t_ids`` (k,), the target turned to the source's pose first when it
    sits turned against it (:func:`_posed_as_source`; the similarity then turned with it)."""
    align = align_similarity(src.mesh.points[s_ids], tgt.mesh.points[t_ids])
    tgt, turn = _posed_as_source(report, tgt, align, min_deg)
    if turn is not None:
        align = align.copy()
        align[:, :3] = align[:, :3] @ turn
    return tgt, align


def transfer_target(job: Job, ctx: RunContext, src: PreparedFace,
                    tgt: PreparedFace) -> TargetResult:
    """Align the source onto one target, build the correspondence, transfer every shape,
    inbetween and point-cache frame, and return the target-local result to author.

    Raises CorrespondenceError (too few landmark pairs), JobError (nothing to transfer),
    TransferError.
    """
    cfg, report = ctx.config, ctx.report
    s_ids, t_ids = src.landmarks.vertex_ids, tgt.landmarks.vertex_ids
    use = src.landmarks.used & tgt.landmarks.used & (s_ids >= 0) & (t_ids >= 0)
    use = _drop_duplicate_pairs(use, s_ids, t_ids, tgt.input.prim_path, report)
    if use.sum() < 6:
        raise CorrespondenceError(
            f"only {int(use.sum())} landmark pairs are usable (need 6); check the review images "
            "or give landmark ids", prim=tgt.input.prim_path)
    tgt, align = _aligned(report, src, tgt, s_ids[use], t_ids[use],
                          cfg.landmarks.pose_turn_min_deg)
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
        ctx.step(stage, done, total, message or tgt.input.prim_path)

    mode = cfg.correspondence.hold_markers
    authored = src.landmarks.view == "override" and tgt.landmarks.view == "override"
    hold = np.full(int(use.sum()), mode == "all" or (mode == "authored" and authored))
    to_world = tgt.input.local_to_world[:3, :3]
    # the target's own millimetres (an asset of other units referenced without the scale that
    # fits it keeps its asset's: facedt_usd.usd.units)
    mm = 1000.0 * (tgt.input.meters_per_unit or job.meters_per_unit)
    mm_canonical = mm * float(np.cbrt(abs(np.linalg.det(to_world)))) / tgt.frame.scale
    with report.timed("transfer"):
        out = transfer_shapes(
            src_mesh, tgt.mesh, s_ids[use], t_ids[use], batch @ lin,
            cfg.correspondence, cfg.transfer, progress=relay, hold_markers=hold,
            source_labels=_part_labels(job.source), target_labels=_part_labels(tgt.input),
            landmarks=(s_ids, t_ids), mm_per_unit=mm_canonical,
            worn=(src.landmarks.worn, tgt.landmarks.worn),
            shapes=_row_names(layout, len(batch)))
    inv = np.linalg.inv(tgt.frame.matrix[:3, :3])
    # the same relative tolerance the transfer applied in canonical space, in local units
    tol = cfg.transfer.sparse_tolerance * tgt.mesh.face_size / tgt.frame.scale
    # (s, nt, 3) target local offsets, turned from canonical in place one shape at a time (the
    # same numbers as one batched product; no second (s, nt, 3) array on a large target)
    local_off = out.target_offsets
    for k in range(len(local_off)):
        local_off[k] = local_off[k] @ inv
        local_off[k][row_norms(local_off[k]) <= tol] = 0.0

    tgt_local = tgt.mesh.with_points(tgt.input.points)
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
        disp = row_norms(off @ to_world)
        per_shape[bs.name] = {
            "max_displacement_mm": float(disp.max() * mm) if disp.size else 0.0,
            "moving_points": int((disp > 0).sum()),
            "inbetweens": len(inbs),
            "solve_s": (float(solve_times[entry["row"]])
                        if entry["row"] < len(solve_times) else None),
        }
        if out.checks is not None:
            check = out.checks[entry["row"]]
            per_shape[bs.name]["checks"] = check
            for w in check["warnings"]:
                report.add("warning", tgt.input.prim_path, f"shape {bs.name}: {w}", "transfer")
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
    _report_contacts(report, tgt.input.prim_path, out, layout)
    t_lm = tgt.landmarks.vertex_ids.copy()
    s_lm = src.landmarks.vertex_ids.copy()
    t_lm[~tgt.landmarks.used] = -1
    s_lm[~src.landmarks.used] = -1
    dist = np.where(out.closest_distance >= 0, out.closest_distance / tgt.frame.scale, -1.0)
    return TargetResult(
        prim_path=tgt.input.prim_path, shapes=tuple(shapes), landmarks=t_lm,
        source_landmarks=s_lm, source_prim=job.source.prim_path,
        closest_source_vertex=out.closest_source_vertex,
        correspondence_distance=dist.astype(np.float32), time_samples=time_samples)
