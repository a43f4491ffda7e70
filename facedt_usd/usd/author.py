"""Author transfer results as USD: a delta layer over the untouched input plus a wrapper.

``OUTDIR/<stem>.facedt.usdc`` (delta) holds ``over``s on the input's prims and ``def``s only
for the prims it adds (BlendShapes, a joint-less Skeleton and its SkelAnimation).
``OUTDIR/<stem>.facedt.usda`` (wrapper) sublayers the delta over the input (by a path relative to
the output, an absolute path or the identifier as given: ``output.input_path``) and copies the
input's stage metadata. See docs/usd.md for the SkelRoot rule. The API writes both into a
staging folder, checks them there as they will resolve from their final place
(:func:`verification_layer`) and renames them into place (:mod:`facedt_usd.outputs`).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os

import numpy as np
from pxr import Ar, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt

from facedt_usd.errors import AuthoringError
from facedt_usd.job import Job, TargetResult
from facedt_usd.outputs import replacing
from facedt_usd.parts import split_ids
from facedt_usd.usd.schema import CORRESPONDENCE_API, SCHEMA_VERSION, register
from facedt_usd.usd.values import enclosing_instance, inherited_animation, points_at_default

__all__ = ["write_outputs", "write_landmarks_only", "output_paths", "file_sha256",
           "skel_root_problem", "input_asset_path", "verification_layer", "INPUT_PATH_MODES"]

INPUT_PATH_MODES = ("relative", "absolute", "identifier")

log = logging.getLogger(__name__)

_STAGE_KEYS = ("upAxis", "metersPerUnit", "defaultPrim", "startTimeCode", "endTimeCode",
               "timeCodesPerSecond", "framesPerSecond", "kilogramsPerUnit")
_RETYPABLE = ("", "Xform", "Scope")
SKEL_NAME = "FaceDT_Skel"
ANIM_NAME = "FaceDT_Anim"


def file_sha256(path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def output_paths(stage_path: str, outdir: str, stem: str | None = None) -> dict:
    """``dict(wrapper=OUTDIR/<stem>.facedt.usda, delta=OUTDIR/<stem>.facedt.usdc)``; the stem
    is the input file's unless given."""
    stem = stem or os.path.splitext(os.path.basename(stage_path))[0]
    return {"wrapper": os.path.join(outdir, f"{stem}.facedt.usda"),
            "delta": os.path.join(outdir, f"{stem}.facedt.usdc")}


def _plain(value):
    """Provenance values as VtDictionary-friendly data (dicts, lists, str, int, float, bool)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (list, tuple)):
        items = [_plain(v) for v in value]
        if items and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
            return Vt.DoubleArray([float(v) for v in items])
        return Vt.StringArray([str(v) for v in items])
    if value is None:
        return ""
    if isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, np.generic):
        return _plain(value.item())
    return str(value)


class _Session:
    """An in-memory stage: root = [delta, input]; every edit goes to the delta."""

    def __init__(self, job: Job):
        register()
        self.input_layer = Sdf.Layer.FindOrOpen(job.stage_path)
        if self.input_layer is None:
            raise AuthoringError("cannot reopen the input layer", prim=job.stage_path)
        self.delta = Sdf.Layer.CreateAnonymous("facedt_delta.usdc")
        self.root = Sdf.Layer.CreateAnonymous("facedt_root.usda")
        self.root.subLayerPaths = [self.delta.identifier, self.input_layer.identifier]
        self.stage = Usd.Stage.Open(self.root, Usd.Stage.LoadAll)
        self.stage.SetEditTarget(Usd.EditTarget(self.delta))
        self.channels: dict = {}  # SkelAnimation path -> the channel names this run added

    def prim(self, path: str):
        """The prim at ``path``, made editable: a prim inside an instance (an instance proxy,
        which takes no overs) has its instance made non-instanceable by an over in the delta
        (the ``instances`` input rule said so before any work); the prototype and its other
        instances are untouched."""
        p = self.stage.GetPrimAtPath(path)
        if not p:
            raise AuthoringError("prim not found on the input stage", prim=path)
        while p.IsInstanceProxy():  # nested instances: the outermost first
            instance = enclosing_instance(p)
            instance.SetInstanceable(False)
            log.info("%s: made non-instanceable in the delta layer to author %s",
                     instance.GetPath(), path)
            p = self.stage.GetPrimAtPath(path)
        return p


def _apply_correspondence(prim, landmarks, source_prim=None, closest=None, dist=None):
    if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(CORRESPONDENCE_API) is not None:
        prim.ApplyAPI(CORRESPONDENCE_API)
    else:
        # the schema registry was built before our plugin was registered (a stage was opened
        # before facedt_usd was imported): record the same apiSchemas entry by name
        log.warning("%s is not in this process's schema registry (import facedt_usd before "
                    "opening stages); recording it by name", CORRESPONDENCE_API)
        prim.AddAppliedSchema(CORRESPONDENCE_API)
    pv = UsdGeom.PrimvarsAPI(prim)
    lm = np.asarray(landmarks, dtype=np.int64).ravel()
    if lm.shape != (68,):
        raise AuthoringError(f"landmarks must hold 68 ids, got {lm.shape}",
                             prim=str(prim.GetPath()))
    pv.CreatePrimvar("facedt:landmarks", Sdf.ValueTypeNames.IntArray,
                     UsdGeom.Tokens.constant).Set(Vt.IntArray([int(v) for v in lm]))
    prim.CreateAttribute("facedt:schemaVersion", Sdf.ValueTypeNames.Int,
                         variability=Sdf.VariabilityUniform).Set(SCHEMA_VERSION)
    if source_prim is not None:
        prim.CreateRelationship("facedt:correspondence:source").SetTargets([source_prim])
    if closest is not None:
        pv.CreatePrimvar("facedt:closestSourceVertex", Sdf.ValueTypeNames.IntArray,
                         UsdGeom.Tokens.vertex).Set(
            Vt.IntArray.FromNumpy(np.asarray(closest, dtype=np.int32)))
    if dist is not None:
        pv.CreatePrimvar("facedt:closestDistance", Sdf.ValueTypeNames.FloatArray,
                         UsdGeom.Tokens.vertex).Set(
            Vt.FloatArray.FromNumpy(np.asarray(dist, dtype=np.float32)))


def _ancestor_skel_root(prim):
    """The nearest SkelRoot above ``prim``, or None."""
    p = prim.GetParent()
    while p and not p.IsPseudoRoot():
        if p.IsA(UsdSkel.Root):
            return p
        p = p.GetParent()
    return None


def skel_root_problem(mesh_prim, face_root_prim=None) -> str | None:
    """Why blend shapes authored on ``mesh_prim`` could not evaluate (None when they can): the
    mesh needs an ancestor SkelRoot, or a parent (the face root for a face made of several
    prims) that may be retyped to one."""
    if _ancestor_skel_root(mesh_prim) is not None:
        return None
    parent = face_root_prim if face_root_prim is not None else mesh_prim.GetParent()
    if parent.IsPseudoRoot() or parent.GetTypeName() not in _RETYPABLE:
        kind = "stage root" if parent.IsPseudoRoot() else parent.GetTypeName()
        return (f"the target is not under a SkelRoot and its parent is a {kind}: blend shapes "
                "cannot evaluate; put the mesh under an Xform (or a SkelRoot) and rerun")
    return None


def _skel_root_for(sess: _Session, mesh_prim, face_root: str | None = None):
    """The SkelRoot the target evaluates under: an ancestor SkelRoot, else the retyped parent
    (for a face made of several prims: the retyped face root, so its meshes share one)."""
    root_prim = sess.prim(face_root) if face_root is not None else None
    problem = skel_root_problem(mesh_prim, root_prim)
    if problem:
        raise AuthoringError(problem, prim=str(mesh_prim.GetPath()))
    existing = _ancestor_skel_root(mesh_prim)
    if existing is not None:
        return existing
    parent = root_prim if root_prim is not None else mesh_prim.GetParent()
    parent.SetTypeName("SkelRoot")  # an over in the delta; SkelRoot is Xformable like Xform
    return parent


def _anim_of(prim):
    if not prim or not prim.HasAPI(UsdSkel.BindingAPI):
        return None
    return inherited_animation(prim)


def _source_animation(sess: _Session, src_paths: list[str]):
    """(names, default weights or None, {time: weights}) of the source's SkelAnimation(s).

    ``src_paths``: the source mesh, or every part mesh of a source made of several prims (their
    animations merged by channel name, first animation wins on a clash).
    """
    anims = []
    for path in src_paths:
        anim = _anim_of(sess.stage.GetPrimAtPath(path))
        if anim is not None and all(a.GetPath() != anim.GetPath() for a in anims):
            anims.append(anim)
    if not anims:
        return None
    names: list[str] = []
    columns = []  # (anim index, channel index) per merged name
    for k, anim in enumerate(anims):
        for j, n in enumerate(str(x) for x in (anim.GetBlendShapesAttr().Get() or [])):
            if n not in names:
                names.append(n)
                columns.append((k, j))
    attrs = [a.GetBlendShapeWeightsAttr() for a in anims]
    times = sorted({t for a in attrs for t in a.GetTimeSamples()})

    def gather(code):
        vals = [a.Get(code) for a in attrs]
        if all(v is None for v in vals):
            return None
        out = np.zeros(len(names), np.float32)
        for i, (k, j) in enumerate(columns):
            v = vals[k]
            if v is not None and j < len(v):
                out[i] = v[j]
        return out

    default = gather(Usd.TimeCode.Default())
    samples = {t: gather(Usd.TimeCode(t)) for t in times}
    return names, default, samples


def _bind_skeleton(sess: _Session, mesh_prim, names: list[str], src_anim, face_root=None,
                   reuse_channels: bool = False):
    """Bind ``mesh_prim`` to a Skeleton whose animation drives ``names``.

    Reuses the target's existing skeleton (and animation, extended with our channels) when it has
    one; else defines a joint-less Skeleton + SkelAnimation under the SkelRoot.
    ``reuse_channels`` (``output.existing_shapes = replace``): a name the animation already
    drives keeps its channel and its weights instead of being refused.
    """
    root = _skel_root_for(sess, mesh_prim, face_root)
    p = mesh_prim.GetParent()
    while p and p != root and not p.IsPseudoRoot():
        if p.GetTypeName() == "":  # UsdSkel stops its traversal at non-Imageable prims
            log.info("%s: typeless prim between the SkelRoot and %s retyped to Xform so "
                     "UsdSkel reaches the mesh", p.GetPath(), mesh_prim.GetPath())
            p.SetTypeName("Xform")
        p = p.GetParent()
    binding = UsdSkel.BindingAPI.Apply(mesh_prim)
    skel = binding.GetInheritedSkeleton()
    if not skel:
        base = root.GetPath().AppendChild(SKEL_NAME)
        skel = UsdSkel.Skeleton.Define(sess.stage, base)
        skel.CreateJointsAttr(Vt.TokenArray([]))
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray([]))
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray([]))
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    skel_binding = UsdSkel.BindingAPI.Apply(skel.GetPrim())
    anim_prim = skel_binding.GetInheritedAnimationSource()
    if anim_prim:
        anim = UsdSkel.Animation(anim_prim)
    else:
        anim = UsdSkel.Animation.Define(sess.stage, skel.GetPath().AppendChild(ANIM_NAME))
        skel_binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    old_names = [str(n) for n in (anim.GetBlendShapesAttr().Get() or [])]
    ours = sess.channels.setdefault(anim.GetPath(), set())
    # a channel this run added for a sibling mesh (the same source weights), or a replaced
    # name's channel (its weights kept), is driven already
    driven = {nm for nm in names if nm in old_names and (nm in ours or reuse_channels)}
    names = [nm for nm in names if nm not in driven]
    clash = sorted(set(old_names) & set(names))
    if clash and anim_prim:
        raise AuthoringError(f"the target's animation already drives channels {clash}: "
                             "set output.existing_shapes = replace (the new shapes take those "
                             "channels) or keep, or rename the target's shapes",
                             prim=str(mesh_prim.GetPath()))
    all_names = old_names + names
    ours.update(names)
    anim.CreateBlendShapesAttr(Vt.TokenArray(all_names))
    wattr = anim.CreateBlendShapeWeightsAttr()
    old_default = wattr.Get(Usd.TimeCode.Default())
    old_default = np.zeros(len(old_names), np.float32) if old_default is None else \
        np.asarray(old_default, np.float32)
    old_times = list(wattr.GetTimeSamples())

    def ours(values_by_name):
        return np.array([values_by_name.get(n, 0.0) for n in names], np.float32)

    new_default = np.zeros(len(names), np.float32)
    new_times: dict = {}
    if src_anim is not None:
        s_names, s_default, s_samples = src_anim
        if s_default is not None:
            new_default = ours(dict(zip(s_names, s_default.tolist())))
        for t, w in s_samples.items():
            new_times[t] = ours(dict(zip(s_names, w.tolist())))
    times = sorted(set(old_times) | set(new_times))
    # the existing channels' values at every time, read before anything is overwritten
    old_at = {t: (np.asarray(wattr.Get(t), np.float32) if old_times else old_default)
              for t in times}
    wattr.Set(Vt.FloatArray.FromNumpy(np.concatenate([old_default, new_default])))
    for t in times:
        n = new_times.get(t, new_default)
        wattr.Set(Vt.FloatArray.FromNumpy(np.concatenate([old_at[t], n])), Usd.TimeCode(t))
    return skel, anim


def _author_shape(sess: _Session, mesh_prim, shape, n_points: int):
    """Define one BlendShape child; sparse pointIndices when that is smaller."""
    offsets = np.asarray(shape.offsets, dtype=np.float64)
    if offsets.shape != (n_points, 3) or not np.isfinite(offsets).all():
        raise AuthoringError(f"shape {shape.name}: offsets must be finite (n={n_points}, 3), "
                             f"got {offsets.shape}", prim=str(mesh_prim.GetPath()))
    arrays = [offsets] + [np.asarray(ib.offsets, np.float64) for ib in shape.inbetweens]
    if shape.normal_offsets is not None:
        arrays.append(np.asarray(shape.normal_offsets, np.float64))
    arrays += [np.asarray(ib.normal_offsets, np.float64) for ib in shape.inbetweens
               if ib.normal_offsets is not None]
    moved = np.zeros(n_points, bool)
    for a in arrays:
        moved |= np.any(a.astype(np.float32) != 0, axis=1)
    idx = np.flatnonzero(moved)
    if idx.size == 0:  # a shape that moves nothing: one explicit zero offset keeps it sparse
        idx = np.array([0])
    m = len(arrays)
    sparse = idx.size * (4 + 12 * m) < n_points * 12 * m  # bytes: indices + values vs dense
    name = Tf.MakeValidIdentifier(shape.name)
    path = mesh_prim.GetPath().AppendChild(name)
    k = 0
    while sess.stage.GetPrimAtPath(path):  # never an over on a prim already there (the
        k += 1  # target's own BlendShape of that name: its pointIndices would stay)
        path = mesh_prim.GetPath().AppendChild(f"{name}_facedt" + (f"{k}" if k > 1 else ""))
    bs = UsdSkel.BlendShape.Define(sess.stage, path)

    def pick(a):
        return Vt.Vec3fArray.FromNumpy((a[idx] if sparse else a).astype(np.float32))

    bs.CreateOffsetsAttr(pick(offsets))
    if sparse:
        bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
    if shape.normal_offsets is not None:
        bs.CreateNormalOffsetsAttr(pick(np.asarray(shape.normal_offsets, np.float64)))
    for ib in sorted(shape.inbetweens, key=lambda s: s.name):
        w = float(ib.weight)
        if w in (0.0, 1.0) or not math.isfinite(w):
            raise AuthoringError(f"inbetween {ib.name} of {shape.name} has weight {w}: must be "
                                 "finite and not 0 or 1", prim=str(mesh_prim.GetPath()))
        inb = bs.CreateInbetween(Tf.MakeValidIdentifier(ib.name))
        inb.SetWeight(w)
        inb.SetOffsets(pick(np.asarray(ib.offsets, np.float64)))
        if ib.normal_offsets is not None:
            inb.SetNormalOffsets(pick(np.asarray(ib.normal_offsets, np.float64)))
    return bs


def _author_target(sess: _Session, job: Job, res: TargetResult, src_anim, face_root=None,
                   existing_shapes: str = "error"):
    prim = sess.prim(res.prim_path)
    if not prim.IsA(UsdGeom.Mesh):
        raise AuthoringError("target is not a Mesh", prim=res.prim_path)
    rest = points_at_default(UsdGeom.Mesh(prim).GetPointsAttr())
    n = 0 if rest is None else len(rest)
    _apply_correspondence(prim, res.landmarks, res.source_prim, res.closest_source_vertex,
                          res.correspondence_distance)
    if res.time_samples is not None:
        times, pts = res.time_samples
        pattr = UsdGeom.Mesh(prim).GetPointsAttr()
        for t, p in zip(np.asarray(times, np.float64), np.asarray(pts, np.float64)):
            pattr.Set(Vt.Vec3fArray.FromNumpy(p.astype(np.float32)), Usd.TimeCode(float(t)))
    if not res.shapes:
        return
    names = [s.name for s in res.shapes]
    if len(set(names)) != len(names):
        raise AuthoringError("duplicate shape names", prim=res.prim_path)
    binding = UsdSkel.BindingAPI(prim)
    # the names a binding lists count whether or not its API is applied (older exporters):
    # authoring over them would drop the target's own shapes from skel:blendShapes
    old_names = [str(x) for x in (binding.GetBlendShapesAttr().Get() or [])]
    old_targets = list(binding.GetBlendShapeTargetsRel().GetTargets()) if old_names else []
    replace = existing_shapes == "replace"
    clash = set(old_names) & set(names)
    if clash and not replace:
        raise AuthoringError(f"the target already has shapes named {sorted(clash)}: set "
                             "output.existing_shapes = replace or keep", prim=res.prim_path)
    if clash and len(old_targets) != len(old_names):
        raise AuthoringError(f"its blendShapes ({len(old_names)}) and blendShapeTargets "
                             f"({len(old_targets)}) differ in length, so the shapes "
                             f"{sorted(clash)} cannot be replaced: fix its binding",
                             prim=res.prim_path)
    paths = {s.name: _author_shape(sess, prim, s, n).GetPath() for s in res.shapes}
    added = [nm for nm in names if nm not in clash]
    # a replaced name keeps its place in the binding and points at the new prim
    kept = [paths[nm] if nm in clash else t for nm, t in zip(old_names, old_targets)] \
        if clash else old_targets
    binding = UsdSkel.BindingAPI.Apply(prim)
    binding.CreateBlendShapesAttr(Vt.TokenArray(old_names + added))
    binding.CreateBlendShapeTargetsRel().SetTargets(kept + [paths[nm] for nm in added])
    _bind_skeleton(sess, prim, names, src_anim, face_root, reuse_channels=replace)


def _save_layer(layer, path: str) -> None:
    """Export ``layer`` to a temp file in the same folder, then rename it into place."""
    try:
        with replacing(path) as tmp:
            if not layer.Export(tmp):
                raise AuthoringError("USD could not write the layer", prim=path)
    except (OSError, Tf.ErrorException) as exc:
        raise AuthoringError(f"cannot write the output ({exc}); check the folder", prim=path)


def _stage_info(src_root, key: str):
    """The input's stage metadata ``key``; for upAxis and metersPerUnit the value USD falls
    back to when the input leaves it unset (written explicitly so the outputs validate and
    mean the same in every client)."""
    if src_root.HasInfo(key):
        return src_root.GetInfo(key)
    if key == "upAxis":
        return str(UsdGeom.GetFallbackUpAxis())
    if key == "metersPerUnit":
        return float(UsdGeom.LinearUnits.centimeters)
    return None


def input_asset_path(mode: str, identifier: str, real_path: str, outdir: str) -> str:
    """The asset path by which the wrapper in ``outdir`` refers to the input.

    mode : ``"relative"`` (a path relative to the output folder, ``./`` or ``../`` first: the
        output folder and the input move together), ``"absolute"`` (the input's absolute path:
        the output folder may move alone), ``"identifier"`` (the input's identifier as given,
        e.g. an asset-resolver URI; a relative one is anchored at the wrapper, like any USD
        asset path).
    identifier : the input as the caller named it; real_path : the file that was read.
    """
    if mode == "absolute":
        return os.path.abspath(real_path)
    if mode == "identifier":
        return identifier
    rel = os.path.relpath(os.path.abspath(real_path), os.path.abspath(outdir))
    return rel if rel.startswith(".") else "./" + rel


def _finish(sess: _Session, job: Job, outdir: str, provenance: dict, input_path: str | None,
            stem: str | None) -> dict:
    try:
        os.makedirs(outdir, exist_ok=True)
    except OSError as exc:
        raise AuthoringError(f"cannot create the output folder ({exc})", prim=outdir)
    if not os.access(outdir, os.W_OK):
        raise AuthoringError("output folder is not writable", prim=outdir)
    out = output_paths(job.stage_path, outdir, stem)
    prov = dict(provenance)
    prov.setdefault("schemaVersion", SCHEMA_VERSION)
    sess.delta.customLayerData = {"facedt": _plain(prov)}
    src_root = sess.input_layer.pseudoRoot
    for key in ("upAxis", "metersPerUnit", "defaultPrim"):  # lets the delta validate alone
        value = _stage_info(src_root, key)
        if value is not None:
            sess.delta.pseudoRoot.SetInfo(key, value)
    _save_layer(sess.delta, out["delta"])

    wrapper = Sdf.Layer.CreateAnonymous("facedt_wrapper.usda")
    if input_path is None:
        input_path = input_asset_path("relative", job.stage_path, job.stage_path, outdir)
    wrapper.subLayerPaths = ["./" + os.path.basename(out["delta"]), input_path]
    for key in _STAGE_KEYS:
        value = _stage_info(src_root, key)
        if value is not None:
            wrapper.pseudoRoot.SetInfo(key, value)
    wrapper.documentation = "facedt-usd output: the transfer delta over the untouched input"
    _save_layer(wrapper, out["wrapper"])
    log.info("wrote %s and %s", out["wrapper"], out["delta"])
    return out


def verification_layer(staged_wrapper: str, final_wrapper: str, staged: dict):
    """An in-memory copy of the staged wrapper whose sublayers point where they will resolve
    once it sits at ``final_wrapper``, with the run's own files (``staged``: {final path:
    staged path}) taken from the staging folder. Open it (its ``identifier``) to check the
    outputs before they are renamed into place; keep the returned layer alive meanwhile.

    Raises AuthoringError naming a sublayer that would not resolve from the output folder.
    """
    layer = Sdf.Layer.FindOrOpen(staged_wrapper)
    if layer is None:
        raise AuthoringError("the written wrapper does not open", prim=final_wrapper)
    resolver = Ar.GetResolver()
    anchor = Ar.ResolvedPath(os.path.abspath(final_wrapper))
    own = {os.path.abspath(k): v for k, v in staged.items()}
    subs = []
    for asset in layer.subLayerPaths:
        ident = resolver.CreateIdentifier(asset, anchor)
        if os.path.abspath(ident) in own:
            subs.append(own[os.path.abspath(ident)])
            continue
        resolved = str(resolver.Resolve(ident))
        if not resolved:
            raise AuthoringError(
                f"its sublayer @{asset}@ would not resolve from {os.path.dirname(str(anchor))}; "
                "use output.input_path = relative or absolute, or pass the input by an "
                "identifier the asset resolver finds", prim=final_wrapper)
        subs.append(resolved)
    copy = Sdf.Layer.CreateAnonymous(os.path.basename(final_wrapper))
    copy.TransferContent(layer)
    copy.subLayerPaths = subs
    return copy


def write_outputs(job: Job, results: list[TargetResult], outdir: str, provenance: dict, *,
                  input_path: str | None = None, stem: str | None = None,
                  existing_shapes: str = "error") -> dict:
    """Author every TargetResult into a delta layer and write the wrapper.

    Parameters
    ----------
    job : Job
    results : list of TargetResult (offsets in each target's local space)
    outdir : str
    provenance : dict (tool version, input hash, resolved config...) -> customLayerData
    input_path : the asset path the wrapper sublayers the input by (:func:`input_asset_path`;
        default: relative to ``outdir``)
    stem : output file stem (default: the input file's)
    existing_shapes : ``output.existing_shapes``: ``"replace"`` lets a result's shape take the
        place of the target's own of that name in its binding (a new prim beside the old one);
        otherwise such a name is an AuthoringError (``keep`` drops them from the results first)

    Returns
    -------
    dict(wrapper=path, delta=path)

    Raises
    ------
    AuthoringError
    """
    sess = _Session(job)
    src = job.source
    if results:
        lm = results[0].source_landmarks
        per_part = split_ids(lm, src) if src.parts else {src.prim_path: lm}
        for path in sorted(per_part):
            _apply_correspondence(sess.prim(path), per_part[path])
    else:
        sess.prim(src.prim_path)
    src_anim = _source_animation(sess, [p[0] for p in src.parts] or [src.prim_path])
    face_root = {p[0]: t.prim_path for t in job.targets for p in t.parts}
    for res in sorted(results, key=lambda r: r.prim_path):
        _author_target(sess, job, res, src_anim, face_root.get(res.prim_path),
                       existing_shapes)
    return _finish(sess, job, outdir, provenance, input_path, stem)


def write_landmarks_only(job: Job, per_face_landmarks: dict, outdir: str,
                         provenance: dict, *, input_path: str | None = None,
                         stem: str | None = None) -> dict:
    """Author ``primvars:facedt:landmarks`` (68 ids, -1 unused) on each named mesh.

    per_face_landmarks : {prim_path: (68,) int}
    """
    sess = _Session(job)
    for path in sorted(per_face_landmarks):
        _apply_correspondence(sess.prim(path), per_face_landmarks[path])
    return _finish(sess, job, outdir, provenance, input_path, stem)
