"""Check outputs with Pixar's own code: UsdSkel skinning (baked into a session layer) and
pxr.UsdValidation.

:func:`verify_outputs` opens the wrapper, and in the stage's *session layer only* (nothing is
saved) drives every authored shape and inbetween to its weight, one per time code, runs
``UsdSkel.BakeSkinning`` and compares the baked points with ``rest + offsets`` (a target skinned
to joints has its joint influences blocked there, a target with animated points is held at its
rest points: the blend shapes are checked alone, the rig's skinning and the mesh's own cache
are theirs, :func:`_open_shapes_alone`). It then bakes the
real animation (when the target's SkelAnimation has time samples) and compares every frame with
the pure-numpy evaluation of :mod:`facedt_usd.usd.evaluate`. BakeSkinning reports success even
when it skinned nothing, so only the comparison counts.
"""

from __future__ import annotations

import logging
from contextlib import contextmanager

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from facedt_usd.checks import Rule, RuleSet
from facedt_usd.errors import AuthoringError
from facedt_usd.job import BlendShapeData, TargetResult
from facedt_usd.usd.evaluate import evaluate_points
from facedt_usd.usd.placement import Placement
from facedt_usd.usd.schema import register
from facedt_usd.usd.values import inherited_animation, points_at_default

__all__ = ["verify_outputs", "OUTPUT_RULES", "UsdValidationRule", "held_layers"]

log = logging.getLogger(__name__)


@contextmanager
def held_layers(path: str):
    """Keep the layers of the stage at ``path`` open (Sdf's registry) while the checks run.

    Every check opens the wrapper afresh (its own session layer); without a stage holding its
    layers each open parses them again from disk (about 1 s per open of a 548k-vertex text
    input). The same layers, so the same checks; nothing is edited through the held stage.
    """
    register()
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Exception:  # pxr's Tf errors: the checks open it themselves and say what is wrong
        stage = None
    try:
        yield stage
    finally:
        del stage


def _open(path):
    register()
    stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    if stage is None:
        raise AuthoringError("the written wrapper does not open", prim=path)
    stage.SetEditTarget(Usd.EditTarget(stage.GetSessionLayer()))
    return stage


def _open_shapes_alone(path, results):
    """(the wrapper opened as :func:`_open` does, {target prim: what was held}): for each target
    mesh of ``results``, what moves its points besides the blend shapes is held in the session
    layer, so that UsdSkel evaluates the authored shapes alone ({report key: what was held},
    empty for a plain mesh).

    * Joint influences (``joint_skinning``): UsdSkel applies blend shapes to the rest points
      and then skins them; a rigged character's skeleton (its animation, or a rest pose that is
      not its bind pose) moves the skinned points away from ``rest + offsets`` whatever the
      shapes are. The influences UsdSkel's skinning query resolves for the mesh (its own, or
      constant ones inherited from an ancestor: a rigid binding of a subtree) are blocked;
      UsdSkel then evaluates the blend shapes alone; the skinning is the rig's.
    * Animated points (``points_animation``): blend shapes add to the points of each time;
      a mesh whose points are a cache of their own is held at its rest points (a default
      in the session layer is stronger than the layers' samples).
    """
    stage = _open(path)
    placement = Placement(stage)  # its UsdSkel cache: one traversal per SkelRoot
    held = {}
    for res in results:
        prim = stage.GetPrimAtPath(res.prim_path)
        out = held[res.prim_path] = {}
        if not prim:
            continue
        query = placement.skinning(prim)
        if query is not None:
            for pv in (query.GetJointIndicesPrimvar(), query.GetJointWeightsPrimvar()):
                if pv and pv.GetAttr().HasAuthoredValue():
                    pv.GetAttr().Block()
                    out["joint_skinning"] = "left out: the rig's own"
        attr = UsdGeom.Mesh(prim).GetPointsAttr()
        n = attr.GetNumTimeSamples()
        if n:  # (one sample and no default, as some exports write frame 1: the same points)
            attr.Set(Vt.Vec3fArray.FromNumpy(points_at_default(attr).astype(np.float32)))
            if n > 1:
                out["points_animation"] = "held at rest: the mesh's own"
    return stage, held


def _anim_of(stage, res: TargetResult):
    prim = stage.GetPrimAtPath(res.prim_path)
    if not prim or not prim.HasAPI(UsdSkel.BindingAPI):
        raise AuthoringError("the output has no skel binding on the target", prim=res.prim_path)
    anim = inherited_animation(prim)
    if anim is None:
        raise AuthoringError("the target's skeleton has no SkelAnimation", prim=res.prim_path)
    return prim, anim


def _rest(stage, path):
    pts = points_at_default(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr())
    if pts is None:
        raise AuthoringError("the output mesh has no points", prim=path)
    return pts


def _bake(stage, times):
    ok = UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(min(times), max(times)))
    if not ok:
        raise AuthoringError("UsdSkel.BakeSkinning failed on the output",
                             prim=stage.GetRootLayer().identifier)


def _as_data(res: TargetResult):
    return [BlendShapeData(name=s.name, prim_path="", offsets=np.asarray(s.offsets, np.float64),
                           inbetweens=tuple(s.inbetweens)) for s in res.shapes]


def _check_probes(wrapper_path, results, tol) -> dict:
    stage, held = _open_shapes_alone(wrapper_path, results)
    probes: dict = {}  # anim path -> list of (name, weight)
    targets = []
    for res in results:
        if not res.shapes:
            continue
        prim, anim = _anim_of(stage, res)
        lst = probes.setdefault(anim.GetPath(), [])
        for s in res.shapes:
            for w in [1.0] + [float(ib.weight) for ib in s.inbetweens]:
                if (s.name, w) not in lst:
                    lst.append((s.name, w))
        targets.append((res, anim.GetPath()))
    if not targets:
        return {}
    n_frames = max(len(v) for v in probes.values())
    for apath, lst in probes.items():
        anim = UsdSkel.Animation(stage.GetPrimAtPath(apath))
        names = [str(n) for n in anim.GetBlendShapesAttr().Get()]
        attr = anim.GetBlendShapeWeightsAttr()
        attr.Clear()  # session-layer spec only
        for f in range(n_frames + 1):  # frame 0 = rest
            w = np.zeros(len(names), np.float32)
            if 1 <= f <= len(lst):
                w[names.index(lst[f - 1][0])] = lst[f - 1][1]
            attr.Set(Vt.FloatArray.FromNumpy(w), Usd.TimeCode(float(f)))
    rests = {res.prim_path: _rest(stage, res.prim_path) for res, _ in targets}
    _bake(stage, [0.0, float(n_frames)])
    out = {}
    for res, apath in targets:
        shapes = {s.name: s for s in res.shapes}
        attr = UsdGeom.Mesh(stage.GetPrimAtPath(res.prim_path)).GetPointsAttr()
        rest = rests[res.prim_path]
        worst = 0.0
        for f, (name, w) in enumerate([("", 0.0)] + probes[apath]):
            baked = np.asarray(attr.Get(Usd.TimeCode(float(f))), np.float64).reshape(-1, 3)
            if name not in shapes and f:
                expect = rest
            elif f == 0:
                expect = rest
            else:
                s = shapes[name]
                off = s.offsets if w == 1.0 else next(
                    ib.offsets for ib in s.inbetweens if float(ib.weight) == w)
                expect = rest + np.asarray(off, np.float64)
            err = float(np.abs(baked - expect).max())
            worst = max(worst, err)
            if not err <= tol:
                label = "rest pose" if f == 0 else f"shape {name} at weight {w:g}"
                raise AuthoringError(f"UsdSkel evaluates {label} {err:.3g} away from the solved "
                                     f"points (tolerance {tol:.3g})", prim=res.prim_path)
        out[res.prim_path] = {"shapes_checked": len(res.shapes),
                              "probes_checked": len(probes[apath]), "max_error": worst}
        out[res.prim_path].update(held[res.prim_path])
    return out


def _check_animation(wrapper_path, results, tol, report) -> None:
    stage, _ = _open_shapes_alone(wrapper_path, results)
    jobs = []
    for res in results:
        if not res.shapes:
            continue
        prim, anim = _anim_of(stage, res)
        attr = anim.GetBlendShapeWeightsAttr()
        times = list(attr.GetTimeSamples())
        if times:
            jobs.append((res, anim, times, _rest(stage, res.prim_path)))
    if not jobs:
        return
    all_times = sorted({t for j in jobs for t in j[2]})
    ours: dict = {}  # animation path -> (animation, the channels of our shapes)
    for res, anim, _t, _r in jobs:
        ours.setdefault(anim.GetPath(), (anim, set()))[1].update(s.name for s in res.shapes)
    for anim, names_ours in ours.values():
        # the target's own channels (a rigged, animated target) held at 0 in the session
        # layer: the bake then shows our shapes alone, as the source's weights drive them
        names = [str(n) for n in anim.GetBlendShapesAttr().Get()]
        off = np.array([n not in names_ours for n in names])
        attr = anim.GetBlendShapeWeightsAttr()
        if off.any():
            values = {t: np.array(attr.Get(t), np.float32) for t in attr.GetTimeSamples()}
            for t, w in values.items():
                w[off] = 0.0
                attr.Set(Vt.FloatArray.FromNumpy(w), Usd.TimeCode(t))
    expected = {}
    for res, anim, times, rest in jobs:
        names = [str(n) for n in anim.GetBlendShapesAttr().Get()]
        data = _as_data(res)
        for t in times:
            w_all = np.asarray(anim.GetBlendShapeWeightsAttr().Get(t), np.float64)
            w = [w_all[names.index(d.name)] for d in data]
            expected[(res.prim_path, t)] = evaluate_points(rest, data, w)
    _bake(stage, all_times)
    for res, anim, times, rest in jobs:
        attr = UsdGeom.Mesh(stage.GetPrimAtPath(res.prim_path)).GetPointsAttr()
        worst = 0.0
        for t in times:
            baked = np.asarray(attr.Get(Usd.TimeCode(t)), np.float64).reshape(-1, 3)
            err = float(np.abs(baked - expected[(res.prim_path, t)]).max())
            worst = max(worst, err)
            if not err <= tol:
                raise AuthoringError(f"UsdSkel evaluates the animation at time {t:g} "
                                     f"{err:.3g} away from the expected points", prim=res.prim_path)
        report[res.prim_path].update(frames_checked=len(times), animation_max_error=worst)


def verify_outputs(wrapper_path: str, results: list[TargetResult], tolerance_abs: float) -> dict:
    """Evaluate every authored shape, inbetween and animated frame with UsdSkel.

    Parameters
    ----------
    wrapper_path : str
    results : list of TargetResult (what the shapes must evaluate to, target local space)
    tolerance_abs : float, in the target's local units (float32 storage: keep it >~1e-6 * size)

    Returns
    -------
    {target prim: {"shapes_checked", "probes_checked", "max_error", ["frames_checked",
    "animation_max_error"]}}

    Raises
    ------
    AuthoringError on any mismatch (names the shape and the error).
    """
    report = _check_probes(wrapper_path, results, tolerance_abs)
    _check_animation(wrapper_path, results, tolerance_abs, report)
    for res in results:
        if res.time_samples is not None:
            stage = _open(wrapper_path)
            attr = UsdGeom.Mesh(stage.GetPrimAtPath(res.prim_path)).GetPointsAttr()
            times, pts = res.time_samples
            err = max(float(np.abs(np.asarray(attr.Get(Usd.TimeCode(float(t))), np.float64)
                                   - np.asarray(p)).max()) for t, p in zip(times, pts))
            if not err <= tolerance_abs:
                raise AuthoringError(f"point cache on the output is {err:.3g} away from the "
                                     "solved points", prim=res.prim_path)
            report.setdefault(res.prim_path, {})["point_cache_max_error"] = err
    return report


class UsdValidationRule(Rule):
    """pxr.UsdValidation on a written layer: its Error findings become warnings of the run
    (``--strict`` makes them fatal); its own warnings are logged."""

    name = "usd-validation"
    description = "every registered pxr.UsdValidation validator passes on the written layer"
    error = AuthoringError

    def check(self, path: str):
        register()
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
        if stage is None:
            yield self.fail(path, "the written layer does not open")
            return
        registry = UsdValidation.ValidationRegistry()
        ctx = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
        found = []
        for err in ctx.Validate(stage):
            if err.HasNoError():
                continue
            sites = ", ".join(str(s.GetPrim().GetPath()) if s.IsPrim() else str(s.GetLayer())
                              for s in err.GetSites()) if hasattr(err, "GetSites") else ""
            text = f"{err.GetName()}: {err.GetMessage()}" + (f" ({sites})" if sites else "")
            found.append((err.GetType() == UsdValidation.ValidationErrorType.Error, text))
        # the validators run in parallel and report in no fixed order: sorted, the report is
        # the same bytes run after run
        for is_error, text in sorted(found):
            if is_error:
                yield self.warn(path, f"UsdValidation: {text}")
            else:
                log.warning("validation %s", text)


OUTPUT_RULES = RuleSet([UsdValidationRule()])
"""Rules run on each written layer (its path), in order."""
