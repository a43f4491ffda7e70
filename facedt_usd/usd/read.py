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

Schema version: ``facedt:schemaVersion`` on job prims and on meshes carrying our
correspondence data, and ``customLayerData["facedt"]["schemaVersion"]`` of facedt outputs
read back: newer than this code -> JobError (upgrade), older -> read with a logged note.
"""

from __future__ import annotations

import json
import logging
import os

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel

from facedt_usd.errors import AuthoringError, InputError, JobError
from facedt_usd.job import BlendShapeData, FaceInput, Inbetween, Job
from facedt_usd.mesh import triangulate
from facedt_usd.parts import merge_parts
from facedt_usd.usd.schema import FRONT_TOKENS, JOB_TYPE, check_schema_version, register

__all__ = ["open_stage", "read_job", "read_face", "mesh_prims", "find_jobs", "part_meshes"]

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


def _points_at_default(attr) -> np.ndarray | None:
    value = attr.Get(Usd.TimeCode.Default())
    if value is None:
        samples = attr.GetTimeSamples()
        if samples:
            value = attr.Get(samples[0])
    return None if value is None else _np(value, np.float64, (-1, 3))


def _has_skel_shapes(prim) -> bool:
    if not prim.HasAPI(UsdSkel.BindingAPI):
        return False
    names = UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get()
    return bool(names)


def _is_point_cache(prim) -> bool:
    return UsdGeom.Mesh(prim).GetPointsAttr().GetNumTimeSamples() > 1


def _topology(prim) -> tuple:
    m = UsdGeom.Mesh(prim)
    c = _np(m.GetFaceVertexCountsAttr().Get(), np.int64)
    i = _np(m.GetFaceVertexIndicesAttr().Get(), np.int64)
    return c.size, i.size, hash(c.tobytes()), hash(i.tobytes())


def _skel_shapes(prim, n: int) -> tuple:
    """UsdSkel blend shapes bound to ``prim`` as dense BlendShapeData, in binding order."""
    binding = UsdSkel.BindingAPI(prim)
    names = list(binding.GetBlendShapesAttr().Get() or [])
    targets = binding.GetBlendShapeTargetsRel().GetForwardedTargets()
    if len(targets) != len(names):
        raise JobError(
            f"skel:blendShapes has {len(names)} names but skel:blendShapeTargets "
            f"{len(targets)} targets; fix the binding", prim=str(prim.GetPath()))
    stage = prim.GetStage()
    out = []
    for name, path in zip(names, targets):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        if not bs:
            raise JobError(f"blend shape target {path} ({name}) is not a BlendShape prim",
                           prim=str(prim.GetPath()))
        idx_attr = bs.GetPointIndicesAttr()
        idx = _np(idx_attr.Get(), np.int64) if idx_attr.HasAuthoredValue() else None

        def dense(value, what):
            if value is None:  # e.g. a shape with only normalOffsets (Pixar's twirl_a)
                return np.zeros((n, 3))
            arr = _np(value, np.float64, (-1, 3))
            if not np.isfinite(arr).all():
                raise JobError(f"{what} of {name} hold NaN or infinite values; fix the shape "
                               "or remove it from skel:blendShapes", prim=str(path))
            if idx is None:
                if arr.shape[0] != n:
                    raise JobError(f"{what} of {name} has {arr.shape[0]} entries for {n} points",
                                   prim=str(path))
                return arr
            if arr.shape[0] != idx.size:
                raise JobError(f"{what} of {name} has {arr.shape[0]} entries but pointIndices "
                               f"{idx.size}", prim=str(path))
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                bad = int(idx[(idx < 0) | (idx >= n)][0])
                raise JobError(f"pointIndices of {name} refer to point {bad} but the mesh has "
                               f"{n} points", prim=str(path))
            full = np.zeros((n, 3))
            np.add.at(full, idx, arr)
            return full

        normals = bs.GetNormalOffsetsAttr().Get()
        inbetweens = []
        for ib in sorted(bs.GetInbetweens(), key=lambda s: s.GetAttr().GetName()):
            ib_n = ib.GetNormalOffsets()
            inbetweens.append(Inbetween(
                name=ib.GetAttr().GetBaseName(), weight=float(ib.GetWeight()),
                offsets=dense(ib.GetOffsets(), "inbetween offsets"),
                normal_offsets=dense(ib_n, "inbetween normalOffsets") if ib_n else None))
        out.append(BlendShapeData(
            name=str(name), prim_path=str(path),
            offsets=dense(bs.GetOffsetsAttr().Get(), "offsets"),
            point_indices=idx,
            normal_offsets=dense(normals, "normalOffsets") if normals else None,
            inbetweens=tuple(inbetweens)))
    return tuple(out)


def _expression_shapes(group, neutral_prim, neutral_points) -> tuple:
    """One dense shape per child mesh of ``group`` with the neutral's topology."""
    topo = _topology(neutral_prim)
    out = []
    for child in group.GetFilteredChildren(_PRED):
        if not child.IsA(UsdGeom.Mesh) or child == neutral_prim or _topology(child) != topo:
            continue
        pts = _points_at_default(UsdGeom.Mesh(child).GetPointsAttr())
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


def _schema_attr(prim) -> None:
    attr = prim.GetAttribute("facedt:schemaVersion")
    if attr and attr.HasAuthoredValue():
        check_schema_version(attr.Get(), str(prim.GetPath()))


def part_meshes(root, exclude: tuple = ()) -> list:
    """Every Mesh under ``root`` (not root itself), instance proxies included, guides and the
    subtrees at the ``exclude`` paths left out, sorted by path."""
    out = []
    it = iter(Usd.PrimRange(root, _PRED))
    for p in it:
        if p == root:
            continue
        if any(p.GetPath().HasPrefix(e) for e in exclude):
            it.PruneChildren()
            continue
        if p.IsA(UsdGeom.Mesh) and \
                UsdGeom.Imageable(p).ComputePurpose() != UsdGeom.Tokens.guide:
            out.append(p)
    return sorted(out, key=lambda p: p.GetPath())


def read_face(stage: Usd.Stage, path: str, with_shapes: bool = False,
              expressions: str | None = None, xform_cache=None) -> FaceInput:
    """Read one face: a Mesh prim, or a prim whose Mesh descendants make the face (merged,
    see :mod:`facedt_usd.parts`). Points at the default time, in the prim's local space.

    Raises
    ------
    JobError
        The prim is missing, or neither a Mesh nor a prim holding meshes; a source without
        any shape.
    MeshError
        Bad topology (no triangle, index out of range).
    """
    prim = stage.GetPrimAtPath(path) if Sdf.Path.IsValidPathString(path) else None
    if not prim:
        raise JobError("no such prim on the stage: check the path (e.g. with usdview)", prim=path)
    cache = xform_cache or UsdGeom.XformCache(Usd.TimeCode.Default())
    if prim.IsA(UsdGeom.Mesh):
        return _read_mesh(stage, prim, path, with_shapes, expressions, cache, True)
    exclude = (Sdf.Path(expressions),) if expressions else ()
    kids = part_meshes(prim, exclude)
    if not kids:
        raise JobError(f"is a {prim.GetTypeName() or 'typeless prim'}, not a Mesh, and holds "
                       "no Mesh: name the face mesh itself or the prim that holds its meshes",
                       prim=path)
    parts = [_read_mesh(stage, k, str(k.GetPath()), with_shapes, expressions, cache, False)
             for k in kids]
    r2w = np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4)
    face = merge_parts(parts, path, r2w)
    if with_shapes and not face.blend_shapes and face.time_samples is None:
        raise JobError("no mesh under this prim has blend shapes or a point cache: nothing to "
                       "transfer (meshes: " + ", ".join(p.prim_path for p in parts) + ")",
                       prim=path)
    log.info("%s: face of %d meshes (%s), %d points", path, len(parts),
             ", ".join(p.name for p in parts), len(face.points))
    return face


def _read_mesh(stage, prim, path, with_shapes, expressions, cache, require_shapes) -> FaceInput:
    """One Mesh prim as a FaceInput (``require_shapes``: a lone source must bring shapes)."""
    _schema_attr(prim)
    mesh = UsdGeom.Mesh(prim)
    pattr = mesh.GetPointsAttr()
    points = _points_at_default(pattr)
    if points is None or points.shape[0] == 0:
        raise JobError("mesh has no points", prim=path)
    counts = _np(mesh.GetFaceVertexCountsAttr().Get(), np.int64)
    indices = _np(mesh.GetFaceVertexIndicesAttr().Get(), np.int64)
    triangulate(counts, indices, points.shape[0], name=path)  # raises MeshError
    l2w = np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4)

    time_samples = None
    times = pattr.GetTimeSamples()
    if len(times) > 1:
        pts = np.stack([_np(pattr.Get(t), np.float64, (-1, 3)) for t in times])
        if pts.shape[1] != points.shape[0]:
            raise JobError("time-sampled points change their count over time: a point cache "
                           "must keep its topology", prim=path)
        time_samples = (np.asarray(times, dtype=np.float64), pts)

    landmarks = None
    lm = UsdGeom.PrimvarsAPI(prim).GetPrimvar("facedt:landmarks")
    if lm and lm.HasAuthoredValue():
        landmarks = _np(lm.Get(), np.int64)
        if landmarks.shape != (68,) or landmarks.max() >= points.shape[0] or landmarks.min() < -1:
            raise JobError("primvars:facedt:landmarks must hold 68 vertex ids (-1 unused) of "
                           "this mesh; fix or remove it", prim=path)

    shapes = ()
    if with_shapes:
        group = stage.GetPrimAtPath(expressions) if expressions else None
        if expressions and not group:
            raise JobError("expression set prim not found", prim=expressions)
        if group is not None and (require_shapes or _matches_group(group, prim)):
            shapes = _expression_shapes(group, prim, points)
        elif _has_skel_shapes(prim):
            shapes = _skel_shapes(prim, points.shape[0])
        elif time_samples is None and require_shapes:
            group = _find_expression_group(prim)
            if group is not None:
                shapes = _expression_shapes(group, prim, points)
        if not shapes and time_samples is None and require_shapes:
            raise JobError("the source has no blend shapes, no expression meshes and no "
                           "point cache: nothing to transfer", prim=path)
    return FaceInput(prim_path=path, points=points, face_vertex_counts=counts,
                     face_vertex_indices=indices, local_to_world=l2w, blend_shapes=shapes,
                     landmarks=landmarks, time_samples=time_samples)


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
    sources = [m for m in meshes if _has_skel_shapes(m) or _is_point_cache(m)]
    if len(sources) != 1:
        listing = ", ".join(str(m.GetPath()) for m in sources) or "none"
        raise JobError(
            f"cannot tell the source: {len(sources)} meshes with blend shapes or point caches "
            f"({listing}); pass --source PRIM or author a FaceDTJob prim")
    src = sources[0]
    root = _skel_root_of(src)
    topo = _topology(src)
    targets = []
    for m in meshes:
        if m == src or UsdGeom.Imageable(m).ComputePurpose() == UsdGeom.Tokens.guide:
            continue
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
    rel = prim.GetRelationship(name)
    return [str(p) for p in rel.GetForwardedTargets()] if rel else []


def _check_authorable(stage, targets) -> None:
    """Refuse, before any work, a target whose blend shapes could not evaluate once authored."""
    from facedt_usd.usd.author import skel_root_problem

    for t in targets:
        if t.parts:
            root = stage.GetPrimAtPath(t.prim_path)
            meshes = [stage.GetPrimAtPath(p[0]) for p in t.parts]
        else:
            root, meshes = None, [stage.GetPrimAtPath(t.prim_path)]
        for m in meshes:
            problem = skel_root_problem(m, root)
            if problem:
                raise AuthoringError(problem, prim=str(m.GetPath()))


def read_job(path, source: str | None = None, targets: list[str] | None = None,
             authoring: bool = False) -> Job:
    """Read the shot at ``path`` into a Job.

    Parameters
    ----------
    path : str
        The shot (.usda/.usdc/.usdz), opened read-only.
    source, targets : optional prim paths overriding the job prim / automatic choice.
    authoring : also refuse (AuthoringError), before any work, a target whose blend shapes
        could not evaluate once authored (no SkelRoot above it and no parent to retype).

    Raises
    ------
    InputError, JobError, MeshError
    """
    stage = open_stage(path)
    for layer in stage.GetUsedLayers():
        data = layer.customLayerData.get("facedt")
        if isinstance(data, dict) and "schemaVersion" in data:
            check_schema_version(data["schemaVersion"], layer.identifier)
    jobs = find_jobs(stage)
    job_prim = None
    options: dict = {}
    front = None
    expressions = None
    if len(jobs) > 1 and not (source and targets):
        raise JobError("several FaceDTJob prims: " + ", ".join(str(j.GetPath()) for j in jobs)
                       + "; pass --source and --target, or keep one job per shot",
                       prim=os.fspath(path))
    if jobs:
        job_prim = jobs[0]
        js = _rel_targets(job_prim, "facedt:source")
        jt = _rel_targets(job_prim, "facedt:targets")
        je = _rel_targets(job_prim, "facedt:expressions")
        jp = str(job_prim.GetPath())
        _schema_attr(job_prim)
        if len(js) > 1:
            raise JobError(f"facedt:source has {len(js)} targets; name exactly one", prim=jp)
        source = source or (js[0] if js else None)
        targets = targets or jt
        expressions = je[0] if je else None
        text = job_prim.GetAttribute("facedt:options").Get() or "{}"
        try:
            options = json.loads(text)
        except json.JSONDecodeError as exc:
            raise JobError(f"facedt:options is not valid JSON ({exc}); fix it", prim=jp)
        if not isinstance(options, dict):
            raise JobError("facedt:options must be a JSON object", prim=jp)
        tok = job_prim.GetAttribute("facedt:front").Get() or ""
        if tok not in FRONT_TOKENS:
            raise JobError(f"facedt:front {tok!r} is not one of {FRONT_TOKENS}", prim=jp)
        front = tok or None
        if not source or not targets:
            raise JobError("the job names no " + ("source" if not source else "targets")
                           + ": author facedt:source / facedt:targets or pass the flags",
                           prim=jp)
    if not source or not targets:
        auto_src, auto_tgt = _auto_job(stage) if not source else (source, None)
        source = source or auto_src
        if not targets:
            targets = auto_tgt or _auto_targets_for(stage, source)
    targets = list(dict.fromkeys(targets))
    if source in targets:
        raise JobError("the source is also listed as a target", prim=source)

    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    src = read_face(stage, source, with_shapes=True, expressions=expressions, xform_cache=cache)
    tgts = tuple(read_face(stage, t, xform_cache=cache) for t in targets)
    _check_disjoint(src, tgts)
    if authoring:
        _check_authorable(stage, tgts)
    time_codes = None
    if stage.HasAuthoredTimeCodeRange():
        time_codes = (float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode()),
                      float(stage.GetTimeCodesPerSecond()))
    log.info("job: source %s (%d shapes), targets %s", source, len(src.blend_shapes), targets)
    return Job(stage_path=os.path.abspath(os.fspath(path)), source=src, targets=tgts,
               up_axis=str(UsdGeom.GetStageUpAxis(stage)),
               meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
               front=front, options=options,
               job_prim=str(job_prim.GetPath()) if job_prim else None, time_codes=time_codes)


def _check_disjoint(src: FaceInput, tgts: tuple) -> None:
    """No mesh may belong to two faces (a target inside the source's root, nested roots)."""
    owner: dict = {}
    for face in (src, *tgts):
        for mesh in ([p[0] for p in face.parts] or [face.prim_path]):
            if mesh in owner:
                raise JobError(f"is part of both {owner[mesh]} and {face.prim_path}: name "
                               "faces whose meshes do not overlap", prim=mesh)
            owner[mesh] = face.prim_path


def _auto_targets_for(stage, source: str) -> list[str]:
    prim = stage.GetPrimAtPath(source)
    if not prim:
        raise JobError("no such prim on the stage: check the path", prim=source)
    root = _skel_root_of(prim) if prim.IsA(UsdGeom.Mesh) else prim
    topo = _topology(prim) if prim.IsA(UsdGeom.Mesh) else None
    out = []
    for m in mesh_prims(stage):
        if m == prim or _has_skel_shapes(m) or _is_point_cache(m):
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
