"""Rules on the composed stage (pxr): what must hold before the meshes' arrays are read.

Each rule is a :class:`~facedt_usd.checks.Rule` run on a :class:`StageSubject` (the open stage
and the resolved :class:`JobPlan`); :data:`STAGE_RULES` lists them in run order. They run for
``validate``, ``process`` and ``landmarks`` alike (``target-skel-root`` only when the command
authors blend shapes), before any landmark or solve work.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from facedt_usd.checks import Rule, RuleSet
from facedt_usd.errors import AuthoringError, InputError, JobError
from facedt_usd.usd.placement import Placement
from facedt_usd.usd.schema import FRONT_TOKENS, check_schema_version

__all__ = ["JobPlan", "StageSubject", "STAGE_RULES", "face_meshes", "drawn_meshes",
           "authored_as_attribute", "skel_shape_names", "has_shapes"]

log = logging.getLogger(__name__)

_PRED = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)


@dataclass
class JobPlan:
    """Who is the source and who are the targets, before anything is read.

    source : prim path; targets : list of prim paths; expressions : prim path or None
    job_prim : path of the FaceDTJob prim, or None; options : dict (empty when unreadable)
    front : str or None (a FRONT_TOKENS entry)
    """

    source: str
    targets: list
    expressions: str | None = None
    job_prim: str | None = None
    options: dict = field(default_factory=dict)
    front: str | None = None


@dataclass
class StageSubject:
    """What the stage rules look at: the stage, its file, the plan, whether blend shapes will
    be authored on the targets. ``units`` collects the ``layer-units`` rule's
    :class:`~facedt_usd.usd.units.FaceUnits` per face path, for the reader to reuse;
    ``placement`` the stage's :class:`~facedt_usd.usd.placement.Placement` (shared with it)."""

    stage: Usd.Stage
    path: str
    plan: JobPlan
    authoring: bool = False
    units: dict = field(default_factory=dict)
    placement: Placement | None = None

    def __post_init__(self):
        if self.placement is None:
            self.placement = Placement(self.stage)


def drawn_meshes(meshes, name: str = "") -> list:
    """The Mesh prims of ``meshes`` a final render draws, in their order: guides never;
    ``proxy``-purpose and invisible ones only when nothing else is left (a renderer draws the
    default and ``render`` meshes *or* the proxies, never both: an asset's proxy head is not a
    second head beside its render head, a hidden helper is not part of the face). ``name``
    labels the info log of what was left out."""
    found = []
    for p in meshes:
        img = UsdGeom.Imageable(p)
        purpose = img.ComputePurpose()
        if purpose != UsdGeom.Tokens.guide:
            found.append((p, purpose == UsdGeom.Tokens.proxy,
                          img.ComputeVisibility() == UsdGeom.Tokens.invisible))
    out = [f for f in found if not f[1]] or found  # the render meshes, else the proxies
    out = [f for f in out if not f[2]] or out  # the visible ones, else all
    if name and len(out) < len(found):
        log.info("%s: %d of its meshes left out (proxy purpose or invisible): %s", name,
                 len(found) - len(out),
                 ", ".join(str(f[0].GetPath()) for f in found if f not in out)[:300])
    return [f[0] for f in out]


def face_meshes(stage, path: str, exclude=()) -> list:
    """The Mesh prims a face is read from: the prim itself when it is a Mesh, else the Meshes
    under it that a final render draws (:func:`drawn_meshes`; the ``exclude`` subtrees left
    out), sorted by path; [] when none. A face made of proxies alone, or hidden as a whole, is
    read as it is."""
    prim = stage.GetPrimAtPath(path) if Sdf.Path.IsValidPathString(path) else None
    if not prim:
        return []
    if prim.IsA(UsdGeom.Mesh):
        return [prim]
    meshes = []
    it = iter(Usd.PrimRange(prim, _PRED))
    for p in it:
        if p == prim:
            continue
        if any(p.GetPath().HasPrefix(Sdf.Path(e)) for e in exclude):
            it.PruneChildren()
            continue
        if p.IsA(UsdGeom.Mesh):
            meshes.append(p)
    return sorted(drawn_meshes(meshes, path), key=lambda p: p.GetPath())


def _faces(subject: StageSubject):
    """(role, prim path, [mesh prims]) of the source then every target."""
    excl = (subject.plan.expressions,) if subject.plan.expressions else ()
    yield "source", subject.plan.source, face_meshes(subject.stage, subject.plan.source, excl)
    for t in subject.plan.targets:
        yield "target", t, face_meshes(subject.stage, t)


class LayersRule(Rule):
    name = "layers"
    description = "every sublayer, reference and payload the shot uses can be found and read"
    error = InputError

    def check(self, s: StageSubject):
        seen = set()
        for layer in s.stage.GetUsedLayers():
            for asset in layer.GetCompositionAssetDependencies():
                if not asset:  # an internal reference or payload (</Prim>): no file to find
                    continue
                resolved = Sdf.ComputeAssetPathRelativeToLayer(layer, asset)
                key = (layer.identifier, asset)
                if key in seen:
                    continue
                seen.add(key)
                problem = _layer_problem(resolved)
                if problem:
                    yield self.fail(resolved or asset, f"{problem} (used by "
                                    f"{os.path.basename(layer.realPath or layer.identifier)} as "
                                    f"{asset!r}): fix or restore that file, or the path to it")


def _layer_problem(path: str) -> str | None:
    detail = ""
    try:
        if path and Sdf.Layer.FindOrOpen(path) is not None:
            return None
    except Exception as exc:  # pxr raises Tf.ErrorException for a malformed layer
        text = str(exc).strip()
        msg = text.rsplit(" : ", 1)[-1].strip(" '\n\t") if text else ""
        detail = f" ({msg[:160]})" if msg else ""
    if not path or ("[" not in path and not os.path.exists(path)):
        return "layer file not found"
    if "[" not in path and not os.access(path, os.R_OK):
        return "layer file is not readable (check its permissions)"
    return "layer cannot be parsed as USD" + detail


class SchemaVersionRule(Rule):
    name = "schema-version"
    description = "facedt data on the stage was written by this facedt-usd or an older one"
    error = JobError

    def check(self, s: StageSubject):
        for layer in s.stage.GetUsedLayers():
            data = layer.customLayerData.get("facedt")
            if isinstance(data, dict) and "schemaVersion" in data:
                check_schema_version(data["schemaVersion"], layer.identifier)
        prims = [s.stage.GetPrimAtPath(s.plan.job_prim)] if s.plan.job_prim else []
        prims += [m for _, _, meshes in _faces(s) for m in meshes]
        for prim in prims:
            attr = prim.GetAttribute("facedt:schemaVersion")
            if attr and attr.HasAuthoredValue():
                check_schema_version(attr.Get(), str(prim.GetPath()))
        return ()


def authored_as_attribute(prim, name: str) -> bool:
    """``name`` is authored as an attribute in some layer of the prim's stack (where the
    schema, or the user, expects a relationship)."""
    return any(spec.attributes.get(name) is not None for spec in prim.GetPrimStack())


class JobPrimRule(Rule):
    name = "job-prim"
    description = ("the FaceDTJob prim's facedt:source/targets/expressions are relationships, "
                   "facedt:options a JSON object string, facedt:front a known token")
    error = JobError

    def check(self, s: StageSubject):
        if not s.plan.job_prim:
            return
        prim = s.stage.GetPrimAtPath(s.plan.job_prim)
        jp = s.plan.job_prim
        for name in ("facedt:source", "facedt:targets", "facedt:expressions"):
            if authored_as_attribute(prim, name):
                yield self.fail(jp, f"{name} is authored as an attribute; it must be a "
                                f"relationship: write `rel {name} = <{'/path/to/prim'}>`")
        src = prim.GetRelationship("facedt:source")
        if src and not authored_as_attribute(prim, "facedt:source") and \
                len(src.GetTargets()) > 1:
            yield self.fail(jp, f"facedt:source has {len(src.GetTargets())} targets; "
                            "name exactly one")
        yield from self._options(prim, jp)
        yield from self._front(prim, jp)

    def _options(self, prim, jp):
        attr = prim.GetAttribute("facedt:options")
        if not attr or not attr.HasAuthoredValue():
            return
        text = attr.Get()
        if not isinstance(text, str):
            yield self.fail(jp, f"facedt:options is a {attr.GetTypeName()}, not a string: "
                            "author `string facedt:options = '{\"stage.option\": value}'`")
            return
        try:
            value = json.loads(text or "{}")
        except json.JSONDecodeError as exc:
            yield self.fail(jp, f"facedt:options is not valid JSON ({exc}); fix it")
            return
        if not isinstance(value, dict):
            yield self.fail(jp, "facedt:options must be a JSON object "
                            "('{\"stage.option\": value}')")

    def _front(self, prim, jp):
        attr = prim.GetAttribute("facedt:front")
        if not attr or not attr.HasAuthoredValue():
            return
        tok = attr.Get()
        if not isinstance(tok, str) or tok not in FRONT_TOKENS:
            yield self.fail(jp, f"facedt:front {tok!r} is not one of "
                            f"{', '.join(t for t in FRONT_TOKENS if t)}")


class FacePrimsRule(Rule):
    name = "face-prims"
    description = ("the source and every target exist and are a Mesh or hold meshes; no face "
                   "is named twice or shares a mesh with another")
    error = JobError

    def check(self, s: StageSubject):
        owner: dict = {}
        if s.plan.source and s.plan.source in s.plan.targets:
            yield self.fail(s.plan.source, "the source is also listed as a target: a face cannot "
                            "be transferred onto itself; drop it from --target/facedt:targets")
        if not s.plan.targets:
            yield self.fail(s.plan.job_prim or s.path, "the job names no targets: author `rel "
                            "facedt:targets` on the job prim or pass --target")
        for role, path, meshes in _faces(s):
            if not path:
                yield self.fail(s.plan.job_prim or s.path, f"the job names no {role}: author "
                                f"`rel facedt:{role if role == 'source' else 'targets'}` on the "
                                f"job prim or pass --{role}")
                continue
            if role == "target" and path == s.plan.source:
                continue
            prim = (s.stage.GetPrimAtPath(path) if Sdf.Path.IsValidPathString(path) else None)
            if not prim:
                yield self.fail(path, f"the {role} prim is not on the stage: check the path "
                                "(e.g. with usdview); if it comes from a reference or payload, "
                                "see the `layers` findings")
                continue
            if not meshes:
                yield self.fail(path, f"the {role} is a {prim.GetTypeName() or 'typeless prim'}"
                                ", not a Mesh, and holds no Mesh: name the face mesh itself or "
                                "the prim that holds its meshes")
            for m in meshes:
                mp = str(m.GetPath())
                if mp in owner:
                    yield self.fail(mp, f"is part of both {owner[mp]} and {path}: name faces "
                                    "whose meshes do not overlap (the source is never a target)")
                owner.setdefault(mp, path)


class PointCacheRule(Rule):
    name = "point-cache"
    description = "time-sampled points keep the mesh's point count"
    error = JobError

    def check(self, s: StageSubject):
        for _, _, meshes in _faces(s):
            for m in meshes:
                attr = UsdGeom.Mesh(m).GetPointsAttr()
                times = attr.GetTimeSamples()
                if len(times) > 1:
                    sizes = {len(attr.Get(t) or []) for t in times}
                    if len(sizes) > 1:
                        yield self.fail(m.GetPath(), "time-sampled points change their count "
                                        "over time: a point cache must keep its topology")


def _n_points(prim) -> int:
    attr = UsdGeom.Mesh(prim).GetPointsAttr()
    value = attr.Get(Usd.TimeCode.Default())
    if value is None and attr.GetTimeSamples():
        value = attr.Get(attr.GetTimeSamples()[0])
    return len(value) if value is not None else 0


class BlendShapesRule(Rule):
    name = "blend-shapes"
    description = ("the source's bound BlendShapes exist, their offsets, normalOffsets and "
                   "pointIndices fit the mesh, inbetween weights are finite and not 0 or 1")
    error = JobError

    def check(self, s: StageSubject):
        _, _, meshes = next(_faces(s))
        for m in meshes:
            n = _n_points(m)
            if not skel_shape_names(m) or not n:  # no points: the mesh-points rule says so
                continue
            if not m.HasAPI(UsdSkel.BindingAPI):
                yield self.warn(str(m.GetPath()), "skel:blendShapes is authored but "
                                "SkelBindingAPI is not applied, so Pixar's UsdSkel and DCCs "
                                "ignore these shapes; they are read and transferred all the "
                                "same: apply the API (prepend apiSchemas = "
                                "[\"SkelBindingAPI\"]) so the source evaluates as read")
            yield from self._binding(m, n)

    def _binding(self, mesh, n):
        binding = UsdSkel.BindingAPI(mesh)
        names = list(binding.GetBlendShapesAttr().Get() or [])
        targets = binding.GetBlendShapeTargetsRel().GetForwardedTargets()
        mp = str(mesh.GetPath())
        if len(targets) != len(names):
            yield self.fail(mp, f"skel:blendShapes has {len(names)} names but "
                            f"skel:blendShapeTargets {len(targets)} targets; fix the binding")
        stage = mesh.GetStage()
        for name, path in zip(names, targets):
            bs = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
            if not bs:
                yield self.fail(path, f"blend shape {name!r} bound on {mp} is "
                                + ("not on the stage" if not stage.GetPrimAtPath(path) else
                                   "not a BlendShape prim")
                                + ": fix skel:blendShapeTargets or remove the name from "
                                "skel:blendShapes")
                continue
            yield from self._shape(bs, str(name), n, mp)

    def _shape(self, bs, name, n, mp):
        path = str(bs.GetPath())
        idx_attr = bs.GetPointIndicesAttr()
        idx = (np.asarray(idx_attr.Get() or [], np.int64) if idx_attr.HasAuthoredValue()
               else None)
        if idx is not None and idx.size and (idx.min() < 0 or idx.max() >= n):
            bad = idx[(idx < 0) | (idx >= n)]
            yield self.fail(path, f"pointIndices of {name} refer to point {int(bad[0])} "
                            f"({bad.size} out of range) but {mp} has {n} points: re-export the "
                            "shape against this mesh")
        want = n if idx is None else idx.size
        arrays = [("offsets", bs.GetOffsetsAttr().Get()),
                  ("normalOffsets", bs.GetNormalOffsetsAttr().Get())]
        for ib in bs.GetInbetweens():
            ib_name = ib.GetAttr().GetBaseName()
            w = ib.GetWeight()
            if w is None or not math.isfinite(float(w)) or float(w) in (0.0, 1.0):
                yield self.fail(path, f"inbetween {ib_name} of {name} has weight {w}: an "
                                "inbetween weight must be finite and neither 0 nor 1 (1 is the "
                                "shape itself; UsdSkel skips it); fix its weight or remove it")
            elif not 0.0 < float(w) < 1.0:
                yield self.warn(path, f"inbetween {ib_name} of {name} has weight {float(w):g}, "
                                "outside (0, 1): UsdSkel evaluates it (beyond the rest pose or "
                                "the full shape) and it is transferred as such; check it is "
                                "intended")
            arrays += [(f"inbetween {ib_name} offsets", ib.GetOffsets()),
                       (f"inbetween {ib_name} normalOffsets", ib.GetNormalOffsets())]
        for what, value in arrays:
            if value is None or (what.endswith("normalOffsets") and not len(value)):
                continue
            arr = np.asarray(value, np.float64).reshape(-1, 3)
            if arr.shape[0] != want:
                yield self.fail(path, f"{what} of {name} has {arr.shape[0]} entries for "
                                + (f"{n} points of {mp}" if idx is None else
                                   f"{idx.size} pointIndices")
                                + ": re-export the shape against this mesh")
            elif not np.isfinite(arr).all():
                k = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
                yield self.fail(path, f"{what} of {name} hold NaN or infinite values (entry "
                                f"{k}); fix the shape or remove it from skel:blendShapes")


def skel_shape_names(prim) -> list:
    """The names ``skel:blendShapes`` lists on a prim, whether or not ``SkelBindingAPI`` is
    applied (older exporters author the binding without it; Pixar's UsdSkel then ignores the
    shapes, the ``blend-shapes`` rule warns, and they are read all the same)."""
    return [str(n) for n in (UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get() or [])]


def has_shapes(prim) -> bool:
    """The mesh prim brings shapes to transfer: a ``skel:blendShapes`` binding or a point
    cache (points with more than one time sample)."""
    if skel_shape_names(prim):
        return True
    return UsdGeom.Mesh(prim).GetPointsAttr().GetNumTimeSamples() > 1


class RolesRule(Rule):
    name = "roles"
    description = ("the source brings blend shapes (or a point cache) that no target has "
                   "instead of it (swapped roles)")
    error = JobError

    def check(self, s: StageSubject):
        faces = list(_faces(s))
        _, src, src_meshes = faces[0]
        if not src_meshes or any(has_shapes(m) for m in src_meshes) or s.plan.expressions:
            return
        shaped = [p for _, p, meshes in faces[1:] if any(has_shapes(m) for m in meshes)]
        if shaped:
            yield self.fail(src, "the source has no blend shapes but the target "
                            f"{shaped[0]} has: the roles look swapped; pass --source "
                            f"{shaped[0]} --target {src} (or fix the job prim's rels)")


class OwnOutputRule(Rule):
    name = "own-output"
    description = "no target already carries a facedt-usd transfer (the tool's output given back)"
    error = JobError

    def check(self, s: StageSubject):
        if not s.authoring:
            return  # reading an output back (its landmarks, its correspondence) is fine
        for role, path, meshes in _faces(s):
            for m in meshes:
                attr = m.GetAttribute("primvars:facedt:closestSourceVertex")
                if role == "target" and attr and attr.HasAuthoredValue():
                    yield self.fail(m.GetPath(), "already holds a facedt-usd transfer "
                                    "(primvars:facedt:closestSourceVertex): this looks like the "
                                    "tool's own output; give the original shot instead")


def inert_skinning(mesh) -> str | None:
    """The path of the Skeleton that ``mesh``'s authored joint influences (its own
    ``primvars:skel:jointIndices`` or an ancestor's) bind it to, or None: what UsdSkel skins
    once a SkelRoot is above the mesh."""
    skel = UsdSkel.BindingAPI(mesh).GetInheritedSkeleton()
    if not skel:
        return None
    p = mesh
    while p and not p.IsPseudoRoot():
        attr = p.GetAttribute("primvars:skel:jointIndices")
        if attr and attr.HasAuthoredValue():
            return str(skel.GetPath())
        p = p.GetParent()
    return None


class TargetSkelRootRule(Rule):
    name = "target-skel-root"
    description = ("blend shapes authored on each target can evaluate (a SkelRoot above it or a "
                   "parent to retype)")
    error = AuthoringError

    def check(self, s: StageSubject):
        if not s.authoring:
            return
        from facedt_usd.usd.author import skel_root_problem

        for role, path, meshes in _faces(s):
            if role != "target" or not meshes:
                continue
            prim = s.stage.GetPrimAtPath(path)
            root = None if prim.IsA(UsdGeom.Mesh) else prim
            inert = []
            for m in meshes:
                problem = skel_root_problem(m, root)
                if problem:
                    yield self.fail(m.GetPath(), problem)
                elif not UsdSkel.Root.Find(m):
                    skel = inert_skinning(m)
                    inert += [(m, skel)] if skel else []
            if inert:
                m, skel = inert[0]
                retyped = root if root is not None else m.GetParent()
                one = len(inert) == 1
                which = (f"its mesh {m.GetName()} carries" if one else
                         f"{len(inert)} of its meshes ({m.GetName()}...) carry")
                it, its = ("it", "its") if one else ("them", "their")
                yield self.warn(path, (
                    f"{which} joint skinning (skel:jointIndices, bound to {skel}) that this "
                    f"shot does not evaluate: no SkelRoot is above {it} (a typed `def Xform` "
                    "that references an asset hides the asset's SkelRoot). The blend shapes "
                    f"need one, so the output retypes {retyped.GetPath()} to SkelRoot and "
                    f"UsdSkel skins {it} there: the output draws {it} posed by the skeleton "
                    f"(its animation, {its} bind transforms), unlike this shot. Reference the "
                    f"asset with a typeless `def` or `def SkelRoot` to see {it} skinned in the "
                    "shot as well"))


class InstancesRule(Rule):
    name = "instances"
    description = ("faces inside instances: the output makes their instance non-instanceable "
                   "to author on them")
    error = AuthoringError

    def check(self, s: StageSubject):
        if not s.authoring:
            return
        from facedt_usd.usd.values import enclosing_instance

        said = set()
        for role, path, meshes in _faces(s):
            for m in meshes:
                instance = enclosing_instance(m)
                if instance is None or instance.GetPath() in said:
                    continue
                said.add(instance.GetPath())
                yield self.warn(instance.GetPath(), (
                    f"the {role} {m.GetPath()} lies inside this instance, whose prims take no "
                    "overs: the output's delta layer makes it non-instanceable (instanceable = "
                    "false) to author the shapes and correspondence there. The prototype and "
                    "its other instances stay instanced; this one no longer shares their "
                    "prototype. To keep it instanced, transfer onto the asset the instance "
                    "references"))


class LayerUnitsRule(Rule):
    name = "layer-units"
    description = ("each face is in the stage's units, or the shot scales the asset layer it "
                   "comes from to fit (metersPerUnit is not rescaled by composition)")
    error = JobError

    def check(self, s: StageSubject):
        from facedt_usd.usd.units import authored_meters_per_unit, face_units

        for _, path, meshes in _faces(s):
            units = s.units[path] = face_units(s.stage, meshes, s.placement)
            if units.mismatch:
                report = self.warn if units.believed else self.note
                yield report(path, units.message())
            elif units.unlikely:
                authored = authored_meters_per_unit(s.stage.GetRootLayer()) is not None
                yield self.warn(path, units.size_message(authored))


STAGE_RULES = RuleSet([LayersRule(), SchemaVersionRule(), JobPrimRule(), FacePrimsRule(),
                       RolesRule(), OwnOutputRule(), PointCacheRule(), BlendShapesRule(),
                       TargetSkelRootRule(), InstancesRule(), LayerUnitsRule()])
"""The stage rules in run order."""
