"""Read a shot into a :class:`facedt_usd.job.Job` (plain numpy, no pxr beyond this module).

Who is the source and who are the targets
-----------------------------------------
1. ``source=`` / ``targets=`` arguments (the CLI flags) win.
2. Else a ``FaceDTJob`` prim (the only one on the stage, or several -> JobError listing them).
3. Else the stage must be unambiguous: exactly one *source candidate* (a Mesh bound to UsdSkel
   blend shapes, or a Mesh with time-sampled points) and at least one *target candidate*: every
   other Mesh that is not a guide, not under the source's SkelRoot (the source character's eyes,
   teeth and expression meshes stay out) and not of the source's exact topology (expression
   meshes stored beside it).

Source forms: UsdSkel blend shapes (dense or sparse, inbetweens, normal offsets), an
expression-mesh set (a prim whose child meshes share the neutral's topology, named by the job's
``facedt:expressions`` rel or found by topology match when the source has no skel shapes), and
point caches (time-sampled points -> ``FaceInput.time_samples``).

Faces made of several prims: when the source or a target names a prim that is not a Mesh (an
Xform, SkelRoot, Scope...), every Mesh under it (instance proxies included, guides and the
job's expression set left out) is a part, in path order; they are merged by
:func:`facedt_usd.parts.merge_parts` into one FaceInput in the root prim's space
(``FaceInput.parts`` records them). A source part brings its own UsdSkel blend shapes.

Checks: :func:`inspect_job` runs the stage rules (:mod:`facedt_usd.usd.rules`) on the composed
stage and the resolved :class:`~facedt_usd.usd.rules.JobPlan`, then reads every mesh's arrays
unchecked and runs the mesh rules (:mod:`facedt_usd.checks.mesh`) on each before the parts are
merged; it returns every problem found. :func:`read_job` raises the first error.

Schema version: ``facedt:schemaVersion`` on job prims and on meshes carrying our
correspondence data, and ``customLayerData["facedt"]["schemaVersion"]`` of facedt outputs
read back: newer than this code -> JobError (upgrade), older -> read with a logged note.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import replace

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel

from facedt_usd.checks import Problem, errors_of, raise_for
from facedt_usd.checks.mesh import MESH_RULES
from facedt_usd.errors import FaceDTError, InputError, JobError, MeshError
from facedt_usd.job import BlendShapeData, FaceInput, Inbetween, Job, SubsetName
from facedt_usd.landmarks.ids import LandmarkIds
from facedt_usd.parts import merge_parts
from facedt_usd.usd.placement import Placement
from facedt_usd.usd.rules import (
    STAGE_RULES,
    JobPlan,
    StageSubject,
    authored_as_attribute,
    drawn_meshes,
    face_meshes,
    has_shapes,
    skel_shape_names,
)
from facedt_usd.usd.schema import FRONT_TOKENS, JOB_TYPE, register
from facedt_usd.usd.values import inherited_animation, points_at_default

__all__ = ["open_stage", "read_job", "inspect_job", "plan_job", "read_face", "mesh_prims",
           "find_jobs", "part_meshes"]

log = logging.getLogger(__name__)

_PRED = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)


def open_stage(path) -> Usd.Stage:
    """Open ``path`` read-only (payloads loaded).

    Raises
    ------
    InputError
        Missing, unreadable or not a USD file.
    """
    register()
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("file not found: check the path", prim=path)
    if not os.path.isfile(path) or not os.access(path, os.R_OK):
        raise InputError("not a readable file: check its permissions", prim=path)
    if Sdf.FileFormat.FindByExtension(os.path.splitext(path)[1].lstrip(".") or "x") is None:
        raise InputError("not a USD file (.usd, .usda, .usdc or .usdz expected)", prim=path)
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        text = str(exc).strip()
        msg = text.rsplit(" : ", 1)[-1].strip(" '") if text else "unknown error"
        raise InputError(f"cannot be read as a USD stage ({msg}); re-export it", prim=path)
    if stage is None:
        raise InputError("cannot be read as a USD stage; re-export it", prim=path)
    return stage


def mesh_prims(stage: Usd.Stage) -> list:
    """Every Mesh on the composed stage, instance proxies included, in traversal order."""
    return [p for p in stage.Traverse(_PRED) if p.IsA(UsdGeom.Mesh)]


def find_jobs(stage: Usd.Stage) -> list:
    """Every FaceDTJob prim, in traversal order."""
    return [p for p in stage.Traverse(_PRED) if p.GetTypeName() == JOB_TYPE]


def _np(value, dtype, shape=None) -> np.ndarray:
    arr = np.asarray(value if value is not None else [], dtype=dtype)
    return arr.reshape(shape) if shape is not None else arr


def _topology(prim) -> tuple:
    m = UsdGeom.Mesh(prim)
    c = _np(m.GetFaceVertexCountsAttr().Get(), np.int64)
    i = _np(m.GetFaceVertexIndicesAttr().Get(), np.int64)
    return c.size, i.size, hash(c.tobytes()), hash(i.tobytes())


def _skel_shapes(prim, n: int) -> tuple:
    """UsdSkel blend shapes bound to ``prim`` as dense BlendShapeData, in binding order.

    The binding was checked by the ``blend-shapes`` rule (:mod:`facedt_usd.usd.rules`)."""
    binding = UsdSkel.BindingAPI(prim)
    names = list(binding.GetBlendShapesAttr().Get() or [])
    targets = binding.GetBlendShapeTargetsRel().GetForwardedTargets()
    stage = prim.GetStage()
    out = []
    for name, path in zip(names, targets):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        idx_attr = bs.GetPointIndicesAttr()
        idx = _np(idx_attr.Get(), np.int64) if idx_attr.HasAuthoredValue() else None

        def dense(value):
            if value is None:  # e.g. a shape with only normalOffsets (Pixar's twirl_a)
                return np.zeros((n, 3))
            arr = _np(value, np.float64, (-1, 3))
            if idx is None:
                return arr
            full = np.zeros((n, 3))
            np.add.at(full, idx, arr)
            return full

        normals = bs.GetNormalOffsetsAttr().Get()
        inbetweens = []
        for ib in sorted(bs.GetInbetweens(), key=lambda s: s.GetAttr().GetName()):
            ib_n = ib.GetNormalOffsets()
            inbetweens.append(Inbetween(
                name=ib.GetAttr().GetBaseName(), weight=float(ib.GetWeight()),
                offsets=dense(ib.GetOffsets()),
                normal_offsets=dense(ib_n) if ib_n else None))
        out.append(BlendShapeData(
            name=str(name), prim_path=str(path), offsets=dense(bs.GetOffsetsAttr().Get()),
            point_indices=idx, normal_offsets=dense(normals) if normals else None,
            inbetweens=tuple(inbetweens)))
    return tuple(out)


def _expression_shapes(group, neutral_prim, neutral_points) -> tuple:
    """One dense shape per child mesh of ``group`` with the neutral's topology."""
    topo = _topology(neutral_prim)
    out = []
    for child in group.GetFilteredChildren(_PRED):
        if not child.IsA(UsdGeom.Mesh) or child == neutral_prim or _topology(child) != topo:
            continue
        pts = points_at_default(UsdGeom.Mesh(child).GetPointsAttr())
        out.append(BlendShapeData(name=child.GetName(), prim_path=str(child.GetPath()),
                                  offsets=pts - neutral_points))
    if not out:
        raise JobError(f"{group.GetPath()} holds no child mesh with the source's topology",
                       prim=str(neutral_prim.GetPath()))
    return tuple(out)


def _find_expression_group(neutral_prim):
    """A prim (not an ancestor of the neutral) whose child meshes all share its topology."""
    topo = _topology(neutral_prim)
    stage = neutral_prim.GetStage()
    found = []
    for prim in stage.Traverse(_PRED):
        if prim.IsA(UsdGeom.Mesh) or neutral_prim.GetPath().HasPrefix(prim.GetPath()):
            continue
        kids = [c for c in prim.GetFilteredChildren(_PRED) if c.IsA(UsdGeom.Mesh)]
        if kids and all(_topology(k) == topo for k in kids):
            found.append(prim)
    if len(found) > 1:
        raise JobError("several expression sets match the source's topology: "
                       + ", ".join(str(p.GetPath()) for p in found)
                       + "; name one with the job's facedt:expressions relationship",
                       prim=str(neutral_prim.GetPath()))
    return found[0] if found else None


def part_meshes(root, exclude: tuple = ()) -> list:
    """Every Mesh under ``root`` (not root itself), instance proxies included, guides and the
    subtrees at the ``exclude`` paths left out, sorted by path."""
    return [m for m in face_meshes(root.GetStage(), str(root.GetPath()),
                                   tuple(str(e) for e in exclude)) if m != root]


def _read_parts(stage, path: str, with_shapes: bool, expressions: str | None,
                cache) -> list[FaceInput]:
    """The Mesh prims of one face read as FaceInputs (one for a Mesh prim), unchecked."""
    prim = stage.GetPrimAtPath(path)
    if prim.IsA(UsdGeom.Mesh):
        return [_read_mesh(stage, prim, path, with_shapes, expressions, cache, True)]
    kids = part_meshes(prim, (Sdf.Path(expressions),) if expressions else ())
    return [_read_mesh(stage, k, str(k.GetPath()), with_shapes, expressions, cache, False)
            for k in kids]


def _checked(parts: list[FaceInput]) -> tuple[list[FaceInput], list[Problem]]:
    """Run the mesh rules on every part; landmark primvars of clean parts become int64 ids."""
    problems = [p for part in parts for p in MESH_RULES.run(part)]
    if errors_of(problems):
        return parts, problems
    out = [part if part.landmarks is None else replace(part, landmarks=LandmarkIds.parse(
        part.landmarks, len(part.points), part.prim_path, "primvars:facedt:landmarks").ids)
        for part in parts]
    out = [part if part.seeds is None else replace(part, seeds=np.asarray(
        part.seeds, dtype=np.int64)) for part in out]  # checked by the seed-primvar rule
    return out, problems


def _merged(stage, path: str, parts: list[FaceInput], cache, with_shapes: bool) -> FaceInput:
    """One FaceInput from the checked parts of a face (the part itself for a Mesh prim)."""
    prim = stage.GetPrimAtPath(path)
    if prim.IsA(UsdGeom.Mesh):
        return parts[0]
    face = merge_parts(parts, path, cache.local_to_world(prim))
    if with_shapes and not face.blend_shapes and face.time_samples is None:
        raise JobError("no mesh under this prim has blend shapes or a point cache: nothing to "
                       "transfer (meshes: " + ", ".join(p.prim_path for p in parts) + ")",
                       prim=path)
    log.info("%s: face of %d meshes (%s), %d points", path, len(parts),
             ", ".join(p.name for p in parts), len(face.points))
    return face


def read_face(stage: Usd.Stage, path: str, with_shapes: bool = False,
              expressions: str | None = None, placement: Placement | None = None) -> FaceInput:
    """Read one face: a Mesh prim, or a prim whose Mesh descendants make the face (merged,
    see :mod:`facedt_usd.parts`). Points at the default time, in the prim's local space;
    ``local_to_world`` as :class:`~facedt_usd.usd.placement.Placement` gives it (a skinned
    mesh at its bind pose).

    Raises
    ------
    JobError
        The prim is missing, or neither a Mesh nor a prim holding meshes; a source without
        any shape.
    MeshError
        Bad topology (no triangle, index out of range), non-finite points...
        (the first error of the mesh rules).
    """
    prim = stage.GetPrimAtPath(path) if Sdf.Path.IsValidPathString(path) else None
    if not prim:
        raise JobError("no such prim on the stage: check the path (e.g. with usdview)", prim=path)
    if not face_meshes(stage, path, (expressions,) if expressions else ()):
        raise JobError(f"is a {prim.GetTypeName() or 'typeless prim'}, not a Mesh, and holds "
                       "no Mesh: name the face mesh itself or the prim that holds its meshes",
                       prim=path)
    cache = placement or Placement(stage)
    parts, problems = _checked(_read_parts(stage, path, with_shapes, expressions, cache))
    raise_for(problems)
    return _merged(stage, path, parts, cache, with_shapes)


def _subset_names(prim, counts: np.ndarray, indices: np.ndarray, n_points: int):
    """(n,) object or None: per vertex, the name of the face GeomSubset its polygons belong to
    (the ``materialBind`` family when the mesh has one, else every face subset; subsets in
    path order, a later one winning a shared vertex), None where none; None for a mesh with
    fewer than two such subsets (one material for the whole mesh names nothing its prim does
    not). Out-of-range subset indices are skipped (the subset rules report them)."""
    subsets = [s for s in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(prim))
               if s.GetElementTypeAttr().Get() == UsdGeom.Tokens.face]
    bound = [s for s in subsets if s.GetFamilyNameAttr().Get() == "materialBind"]
    subsets = bound or subsets
    if len(subsets) < 2 or not _consistent(counts, indices) or not len(counts):
        return None
    names = np.full(n_points, None, dtype=object)
    for s in sorted(subsets, key=lambda s: str(s.GetPath())):
        faces = _np(s.GetIndicesAttr().Get(), np.int64)
        chosen = np.zeros(len(counts), dtype=bool)
        chosen[faces[(faces >= 0) & (faces < len(counts))]] = True
        v = indices[np.repeat(chosen, counts)]  # the corners of its polygons
        names[v[(v >= 0) & (v < n_points)]] = SubsetName(s.GetPrim().GetName())
    return names


def _consistent(counts: np.ndarray, indices: np.ndarray) -> bool:
    """Whether ``counts`` (f,) and ``indices`` (sum,) describe polygons at all (a topology the
    mesh rules will refuse is left to them, untouched)."""
    return counts.ndim == 1 and indices.ndim == 1 and not (counts < 0).any() and \
        int(counts.sum()) == len(indices)


def _without_holes(counts: np.ndarray, indices: np.ndarray, holes: np.ndarray, path: str):
    """(counts, indices) without the polygons listed in the mesh's ``holeIndices`` (USD draws
    them as holes: an eye or mouth opening cut that way is an opening here too). Vertex ids are
    unchanged (vertices of hole polygons alone become unused points); a topology the mesh rules
    will refuse is returned as it is."""
    if not _consistent(counts, indices):
        return counts, indices
    keep = np.ones(len(counts), dtype=bool)
    h = holes[(holes >= 0) & (holes < len(counts))]
    keep[h] = False
    if not keep.any():
        raise MeshError("every polygon is listed in holeIndices, so USD draws nothing of this "
                        "mesh: clear its holeIndices or name the mesh that holds the face",
                        prim=path)
    log.info("%s: %d hole polygon(s) (holeIndices) left out", path, int((~keep).sum()))
    return counts[keep], indices[np.repeat(keep, counts)]


def _front_winding(counts: np.ndarray, indices: np.ndarray, path: str, left: bool,
                   mirrored: bool) -> np.ndarray:
    """(sum,) indices with every polygon's vertex order reversed, so that counter-clockwise in
    world space is the side USD draws as the front: a ``leftHanded`` mesh, or one under a
    mirroring transform (negative determinant: renderers flip its winding), and not both.
    Polygon numbering and vertex ids are unchanged; a topology the mesh rules will refuse is
    returned as it is."""
    if not _consistent(counts, indices):
        return indices
    starts = np.repeat(np.cumsum(counts) - counts, counts)
    pos = np.arange(len(indices)) - starts
    log.info("%s: %s: its polygons are read in reverse so their front is the side USD draws",
             path, "left-handed" if left else "under a mirroring transform")
    return indices[starts + np.repeat(counts, counts) - 1 - pos]


def _read_mesh(stage, prim, path, with_shapes, expressions, cache, require_shapes) -> FaceInput:
    """One Mesh prim as a FaceInput, unchecked (the mesh rules judge its arrays;
    ``require_shapes``: a lone source must bring shapes)."""
    mesh = UsdGeom.Mesh(prim)
    pattr = mesh.GetPointsAttr()
    points = points_at_default(pattr)
    points = np.zeros((0, 3)) if points is None else points
    counts = _np(mesh.GetFaceVertexCountsAttr().Get(), np.int64)
    indices = _np(mesh.GetFaceVertexIndicesAttr().Get(), np.int64)
    l2w = cache.local_to_world(prim)
    subsets = _subset_names(prim, counts, indices, len(points))
    holes = mesh.GetHoleIndicesAttr().Get()
    if holes is not None and len(holes):
        counts, indices = _without_holes(counts, indices, _np(holes, np.int64), path)
    left = mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
    mirrored = bool(np.isfinite(l2w).all() and np.linalg.det(l2w[:3, :3]) < 0)
    if left != mirrored:
        indices = _front_winding(counts, indices, path, left, mirrored)

    time_samples = None
    times = pattr.GetTimeSamples()
    if len(times) > 1:
        pts = np.stack([_np(pattr.Get(t), np.float64, (-1, 3)) for t in times])
        time_samples = (np.asarray(times, dtype=np.float64), pts)

    landmarks = None
    lm = UsdGeom.PrimvarsAPI(prim).GetPrimvar("facedt:landmarks")
    if lm and lm.HasAuthoredValue():
        value = lm.Get()
        landmarks = np.asarray(list(value) if value is not None else [])  # LandmarkIds checks
    seeds = None
    sv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("facedt:seeds")
    if sv and sv.HasAuthoredValue():
        value = sv.Get()
        seeds = np.asarray(list(value) if value is not None else [])  # seed-primvar rule checks

    shapes = ()
    if with_shapes and len(points) >= 3:  # fewer: the mesh-points rule refuses the mesh
        shapes = _source_shapes(stage, prim, path, points, expressions, time_samples,
                                require_shapes)
    names = existing_shape_names(prim)
    return FaceInput(prim_path=path, points=points, face_vertex_counts=counts,
                     face_vertex_indices=indices, local_to_world=l2w, blend_shapes=shapes,
                     landmarks=landmarks, time_samples=time_samples, seeds=seeds,
                     existing_shapes=((path, names),) if names else (), subsets=subsets,
                     placed_by=cache.placed_by(prim))


def existing_shape_names(prim) -> tuple:
    """The blend-shape names a Mesh prim already has: those its binding lists, then the
    channels of its skeleton's animation it does not list (a name an authored shape would
    clash with), in order, each once."""
    names = skel_shape_names(prim)
    anim = inherited_animation(prim)
    if anim is not None:
        names += [str(n) for n in (anim.GetBlendShapesAttr().Get() or [])]
    return tuple(dict.fromkeys(names))


def _source_shapes(stage, prim, path, points, expressions, time_samples, require_shapes):
    group = stage.GetPrimAtPath(expressions) if expressions else None
    if expressions and not group:
        raise JobError("expression set prim not found", prim=expressions)
    shapes = ()
    if group is not None and (require_shapes or _matches_group(group, prim)):
        shapes = _expression_shapes(group, prim, points)
    elif skel_shape_names(prim):
        shapes = _skel_shapes(prim, points.shape[0])
    elif time_samples is None and require_shapes:
        group = _find_expression_group(prim)
        if group is not None:
            shapes = _expression_shapes(group, prim, points)
    if not shapes and time_samples is None and require_shapes:
        loose = [c.GetName() for c in prim.GetChildren() if c.IsA(UsdSkel.BlendShape)]
        hint = (f"; it has {len(loose)} BlendShape prim(s) ({', '.join(loose[:4])}"
                f"{', ...' if len(loose) > 4 else ''}) that skel:blendShapes does not list: "
                "bind them (skel:blendShapes and skel:blendShapeTargets)") if loose else ""
        raise JobError("the source has no blend shapes, no expression meshes and no "
                       "point cache: nothing to transfer" + hint, prim=path)
    return shapes


def _matches_group(group, prim) -> bool:
    topo = _topology(prim)
    return any(c.IsA(UsdGeom.Mesh) and _topology(c) == topo
               for c in group.GetFilteredChildren(_PRED))


def _skel_root_of(prim):
    p = prim
    while p and not p.IsPseudoRoot():
        if p.IsA(UsdSkel.Root):
            return p
        p = p.GetParent()
    return None


def _auto_job(stage) -> tuple[str, list[str]]:
    meshes = mesh_prims(stage)
    sources = [m for m in meshes if has_shapes(m)]
    if len(sources) != 1:
        listing = ", ".join(str(m.GetPath()) for m in sources) or "none"
        raise JobError(
            f"cannot tell the source: {len(sources)} meshes with blend shapes or point caches "
            f"({listing}); pass --source PRIM or author a FaceDTJob prim")
    src = sources[0]
    root = _skel_root_of(src)
    topo = _topology(src)
    targets = []
    for m in drawn_meshes([m for m in meshes if m != src]):
        if root is not None and m.GetPath().HasPrefix(root.GetPath()):
            continue
        if _topology(m) == topo:
            continue
        targets.append(str(m.GetPath()))
    if not targets:
        raise JobError(
            f"the source {src.GetPath()} is the only face: no mesh outside its SkelRoot to "
            "transfer onto; pass --target PRIM or author a FaceDTJob prim")
    return str(src.GetPath()), targets


def _rel_targets(prim, name) -> list[str]:
    """Forwarded targets of the relationship ``name`` ([] when it is missing or authored as an
    attribute: the ``job-prim`` rule says so)."""
    if authored_as_attribute(prim, name):
        return []
    rel = prim.GetRelationship(name)
    try:
        return [str(p) for p in rel.GetForwardedTargets()] if rel else []
    except Tf.ErrorException:
        return []


def plan_job(stage, path, source: str | None = None,
             targets: list[str] | None = None) -> JobPlan:
    """Who is the source and who are the targets (flags, else the FaceDTJob prim, else the
    stage's only candidates). The job prim's attributes are judged by the ``job-prim`` rule;
    a job prim that names no source or targets gives an empty entry (the ``face-prims`` rule
    says so).

    Raises JobError when the stage leaves the roles ambiguous.
    """
    jobs = find_jobs(stage)
    plan = JobPlan(source="", targets=[])
    if len(jobs) > 1 and not (source and targets):
        raise JobError("several FaceDTJob prims: " + ", ".join(str(j.GetPath()) for j in jobs)
                       + "; pass --source and --target, or keep one job per shot",
                       prim=os.fspath(path))
    if jobs:
        job_prim = jobs[0]
        js = _rel_targets(job_prim, "facedt:source")
        je = _rel_targets(job_prim, "facedt:expressions")
        plan.job_prim = str(job_prim.GetPath())
        plan.source = source or (js[0] if js else "")
        plan.targets = list(targets or _rel_targets(job_prim, "facedt:targets"))
        plan.expressions = je[0] if je else None
        text = job_prim.GetAttribute("facedt:options").Get()
        try:
            options = json.loads(text) if isinstance(text, str) and text else {}
        except json.JSONDecodeError:
            options = {}
        plan.options = options if isinstance(options, dict) else {}
        tok = job_prim.GetAttribute("facedt:front").Get()
        plan.front = tok if isinstance(tok, str) and tok in FRONT_TOKENS and tok else None
        return plan
    if not source or not targets:
        auto_src, auto_tgt = _auto_job(stage) if not source else (source, None)
        source = source or auto_src
        if not targets:
            targets = auto_tgt or _auto_targets_for(stage, source)
    plan.source, plan.targets = source, list(dict.fromkeys(targets))
    return plan


def inspect_job(path, source: str | None = None, targets: list[str] | None = None,
                authoring: bool = False) -> tuple[Job | None, list[Problem]]:
    """Open the shot, run every input rule (stage, then mesh rules) and read the job.

    Returns
    -------
    (job, problems): ``job`` is None when a problem of severity ``error`` was found (the
    rules after a failed set are not run: the arrays they judge cannot be read).

    Raises
    ------
    InputError
        The file cannot be opened; JobError: the roles cannot be told.
    """
    stage = open_stage(path)
    plan = plan_job(stage, path, source, targets)
    subject = StageSubject(stage, os.fspath(path), plan, authoring)
    problems = STAGE_RULES.run(subject)
    if errors_of(problems):
        return None, problems
    cache = subject.placement  # the layer-units rule's
    faces = []
    for i, face_path in enumerate([plan.source, *plan.targets]):
        try:
            parts, found = _checked(_read_parts(stage, face_path, i == 0, plan.expressions,
                                                cache))
            problems += found
            if not errors_of(found):
                face = _merged(stage, face_path, parts, cache, i == 0)
                units = subject.units.get(face_path)  # the layer-units rule's
                faces.append(replace(face, meters_per_unit=units and units.meters_per_unit))
        except FaceDTError as exc:
            problems.append(Problem("read", "error", exc.prim or face_path, exc.detail,
                                    type(exc)))
    if errors_of(problems):
        return None, problems
    time_codes = None
    if stage.HasAuthoredTimeCodeRange():
        time_codes = (float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode()),
                      float(stage.GetTimeCodesPerSecond()))
    log.info("job: source %s (%d shapes), targets %s", plan.source,
             len(faces[0].blend_shapes), plan.targets)
    job = Job(stage_path=os.path.abspath(os.fspath(path)), source=faces[0],
              targets=tuple(faces[1:]), up_axis=str(UsdGeom.GetStageUpAxis(stage)),
              meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
              front=plan.front, options=plan.options, job_prim=plan.job_prim,
              time_codes=time_codes)
    return job, problems


def read_job(path, source: str | None = None, targets: list[str] | None = None,
             authoring: bool = False) -> Job:
    """Read the shot at ``path`` into a Job, refusing it on the first error of the input rules
    (:func:`inspect_job` returns them all).

    Parameters
    ----------
    path : str
        The shot (.usda/.usdc/.usdz), opened read-only.
    source, targets : optional prim paths overriding the job prim / automatic choice.
    authoring : also refuse (AuthoringError), before any work, a target whose blend shapes
        could not evaluate once authored (no SkelRoot above it and no parent to retype).

    Raises
    ------
    InputError, JobError, MeshError, LandmarkIdsError, AuthoringError
    """
    job, problems = inspect_job(path, source, targets, authoring)
    raise_for(problems)
    return job


def _auto_targets_for(stage, source: str) -> list[str]:
    prim = stage.GetPrimAtPath(source) if Sdf.Path.IsValidPathString(source) else None
    if not prim:
        raise JobError("the source prim is not on the stage: check the path (e.g. with "
                       "usdview)", prim=source)
    root = _skel_root_of(prim) if prim.IsA(UsdGeom.Mesh) else prim
    topo = _topology(prim) if prim.IsA(UsdGeom.Mesh) else None
    out = []
    for m in drawn_meshes(mesh_prims(stage)):
        if m == prim or has_shapes(m):
            continue
        if root is not None and m.GetPath().HasPrefix(root.GetPath()):
            continue
        if topo is not None and _topology(m) == topo:
            continue
        out.append(str(m.GetPath()))
    if not out:
        raise JobError("no target candidate besides the source; pass --target PRIM",
                       prim=source)
    return out
