"""Generator of the contract corpus: bad, odd and hostile shots made from one tiny fixture.

:func:`base_shot` writes the fixture (tests/test_pipeline.make_shot: a source ellipsoid with
three sparse shapes under a SkelRoot, a target of another tessellation and scale, landmark ids
authored on both). Each case of :data:`CASES` copies it into its own folder and breaks one
thing with pxr (or the file system), then names the command line to run, the exit code the
contract documents for it and words the message must hold (the prim or file and the remedy).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

SRC, TGT = "/World/Src/Face", "/World/Tgt/Face"


@dataclass
class Case:
    """One shot of the corpus.

    make : (folder) -> None, breaks the copied fixture in ``folder`` (shot.usda inside)
    command : ``validate`` or ``process``, args : extra CLI args ({dir} = the case folder)
    code : the documented exit code; words : each must appear in stderr
    same_in_validate : a ``process`` case that ``validate`` must refuse with the same code
    """

    name: str
    make: Callable
    code: int
    words: tuple
    command: str = "validate"
    args: tuple = ()
    stage: str = "shot.usda"
    same_in_validate: bool = True
    warn_rule: str | None = None
    extra: dict = field(default_factory=dict)


def base_shot(folder: Path) -> Path:
    from tests.test_pipeline import make_shot

    folder.mkdir(parents=True, exist_ok=True)
    return make_shot(folder)


def _edit(fn):
    """A case maker that opens shot.usda, calls ``fn(stage)`` and saves."""

    def make(folder: Path):
        stage = Usd.Stage.Open(str(folder / "shot.usda"))
        fn(stage)
        stage.GetRootLayer().Save()

    return make


def _mesh(stage, path=TGT):
    return UsdGeom.Mesh(stage.GetPrimAtPath(path))


def _set_points(path, fn):
    def edit(stage):
        attr = _mesh(stage, path).GetPointsAttr()
        pts = np.asarray(attr.Get(), np.float64)
        attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(fn(pts), np.float32).reshape(-1, 3)))
    return _edit(edit)


def _set_topology(path=TGT, counts=None, indices=None):
    def edit(stage):
        m = _mesh(stage, path)
        c = np.asarray(m.GetFaceVertexCountsAttr().Get())
        i = np.asarray(m.GetFaceVertexIndicesAttr().Get())
        if counts is not None:
            m.GetFaceVertexCountsAttr().Set(Vt.IntArray([int(v) for v in counts(c, i)]))
        if indices is not None:
            m.GetFaceVertexIndicesAttr().Set(Vt.IntArray([int(v) for v in indices(c, i)]))
    return _edit(edit)


def _job(source=SRC, targets=(TGT,), **attrs):
    """A FaceDTJob prim /World/Job; attrs: name -> (type name or None for a rel, value)."""
    def edit(stage):
        job = stage.DefinePrim("/World/Job", "FaceDTJob")
        if source is not None:
            job.CreateRelationship("facedt:source").SetTargets([Sdf.Path(source)])
        if targets is not None:
            job.CreateRelationship("facedt:targets").SetTargets([Sdf.Path(t) for t in targets])
        for name, (tname, value) in attrs.items():
            if tname is None:
                job.CreateRelationship(name).SetTargets([Sdf.Path(v) for v in value])
            else:  # written as a spec: the schema's own type would refuse a wrong one
                spec = stage.GetRootLayer().GetPrimAtPath("/World/Job")
                attr = Sdf.AttributeSpec(spec, name, getattr(Sdf.ValueTypeNames, tname))
                attr.default = value
    return _edit(edit)


def _shape(name="bulgeL"):
    return f"{SRC}/{name}"


def _blend(fn, name="bulgeL"):
    def edit(stage):
        fn(UsdSkel.BlendShape(stage.GetPrimAtPath(_shape(name))), stage)
    return _edit(edit)


def _binding(fn):
    def edit(stage):
        fn(UsdSkel.BindingAPI(stage.GetPrimAtPath(SRC)), stage)
    return _edit(edit)


def _landmarks(value, type_name="IntArray", path=TGT):
    def edit(stage):
        prim = stage.GetPrimAtPath(path)
        prim.RemoveProperty("primvars:facedt:landmarks")
        UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
            "facedt:landmarks", getattr(Sdf.ValueTypeNames, type_name),
            UsdGeom.Tokens.constant).Set(value)
    return _edit(edit)


def _write(name, data: bytes | str):
    def make(folder: Path):
        p = folder / name
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return make


def _json(data, name="lm.json"):
    return _write(name, data if isinstance(data, (bytes, str)) else json.dumps(data))


def _both(*makers):
    def make(folder):
        for m in makers:
            m(folder)
    return make


def _sublayer(asset, content=None):
    def make(folder: Path):
        if content is not None:
            (folder / asset).write_bytes(content)
        layer = Sdf.Layer.FindOrOpen(str(folder / "shot.usda"))
        layer.subLayerPaths.append(asset)
        layer.Save()
    return make


def _reference(asset, content=None, payload=False):
    def make(folder: Path):
        if content is not None:
            (folder / asset).write_bytes(content)
        stage = Usd.Stage.Open(str(folder / "shot.usda"))
        prim = stage.DefinePrim("/World/Extra", "Xform")
        if payload:
            prim.GetPayloads().AddPayload(asset)
        else:
            prim.GetReferences().AddReference(asset)
        stage.GetRootLayer().Save()
    return make


def _flip_every_other(c, i):
    starts = np.concatenate([[0], np.cumsum(c)[:-1]])
    out = i.copy()
    for k, (s, n) in enumerate(zip(starts, c)):
        if k % 2:
            out[s:s + n] = i[s:s + n][::-1]
    return out


def _zero_scale(stage):
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Tgt"))
    for op in xf.GetOrderedXformOps():
        if op.GetOpType() == UsdGeom.XformOp.TypeScale:
            op.Set(Gf.Vec3f(2.0, 0.0, 2.0))


def _nan_translate(stage):
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Tgt"))
    for op in xf.GetOrderedXformOps():
        if op.GetOpType() == UsdGeom.XformOp.TypeTranslate:
            op.Set(Gf.Vec3d(float("nan"), 0, 0))


def _move_target_to_root(stage):
    m = _mesh(stage)
    loose = UsdGeom.Mesh.Define(stage, "/Loose")
    for name in ("points", "faceVertexCounts", "faceVertexIndices"):
        loose.GetPrim().CreateAttribute(name, m.GetPrim().GetAttribute(name).GetTypeName()).Set(
            m.GetPrim().GetAttribute(name).Get())


def _target_shape_like_source(stage):
    """The target binds a BlendShape of its own named as one of the source's (``chin``)."""
    m = _mesh(stage)
    bs = UsdSkel.BlendShape.Define(stage, TGT + "/chin")
    bs.CreateOffsetsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0.01, 0)]))
    bs.CreatePointIndicesAttr(Vt.IntArray([0]))
    b = UsdSkel.BindingAPI.Apply(m.GetPrim())
    b.CreateBlendShapesAttr(Vt.TokenArray(["chin"]))
    b.CreateBlendShapeTargetsRel().SetTargets([bs.GetPath()])


def _points_at_frame_one_only(stage):
    """The target's points as one time sample (frame 1) and no default value, as some DCC
    exports write them."""
    attr = _mesh(stage).GetPointsAttr()
    value = attr.Get()
    attr.Clear()
    attr.Set(value, 1.0)


def _unbind_source(stage):
    """The source's BlendShape prims stay, its skel:blendShapes / blendShapeTargets go."""
    spec = stage.GetRootLayer().GetPrimAtPath(SRC)
    for name in ("skel:blendShapes", "skel:blendShapeTargets"):
        prop = spec.properties.get(name)
        if prop:
            spec.RemoveProperty(prop)


def _ids(n=68, start=0):
    return Vt.IntArray(list(range(start, start + n)))


def _out(folder: Path, kind: str):
    out = folder / "out"
    if kind == "file":
        out.write_text("x")
    elif kind == "review-file":
        out.mkdir()
        (out / "review").write_text("x")
    elif kind == "report-folder":
        (out / "report.json").mkdir(parents=True)
    elif kind == "wrapper-folder":
        (out / "shot.facedt.usda").mkdir(parents=True)
    elif kind == "under-file":
        (folder / "blocker").write_text("x")


def _outdir(kind):
    return lambda folder: _out(folder, kind)


def _nothing(folder):
    pass


def _remove(name):
    return lambda folder: (folder / name).unlink()


OUT = ("-o", "{dir}/out")  # process output folder
LMJ = ("--landmarks-json", "{dir}/lm.json")

CASES = [
    # ---- the file itself (exit 3) --------------------------------------------------------
    Case("missing-file", _remove("shot.usda"), 3, ("shot.usda", "not found")),
    Case("folder-as-file", lambda f: (f / "dir.usda").mkdir(), 3, ("dir.usda", "readable"),
         stage="dir.usda"),
    Case("not-usd-extension", _write("shot.txt", "hello"), 3, ("shot.txt", "not a USD file"),
         stage="shot.txt"),
    Case("garbage-usda", _write("bad.usda", "#usda 1.0\ndef Mesh \"A\" {{{ points = ["), 3,
         ("bad.usda", "re-export"), stage="bad.usda"),
    Case("garbage-usdc", _write("bad.usdc", b"PXR-USDC" + bytes(range(256)) * 4), 3,
         ("bad.usdc", "re-export"), stage="bad.usdc"),
    Case("empty-usda", _write("empty.usda", ""), 3, ("empty.usda",), stage="empty.usda"),
    Case("fake-usdz", _write("fake.usdz", b"not a zip at all"), 3, ("fake.usdz",),
         stage="fake.usdz"),
    Case("missing-sublayer", _sublayer("gone.usda"), 3, ("gone.usda", "not found")),
    Case("corrupt-sublayer", _sublayer("broken.usda", b"#usda 1.0\n(((garbage"), 3,
         ("broken.usda", "cannot be parsed")),
    Case("missing-reference", _reference("nothere.usda"), 3, ("nothere.usda", "not found")),
    Case("corrupt-reference", _reference("junk.usdc", b"\x00\x01junk" * 50), 3,
         ("junk.usdc", "cannot be parsed")),
    Case("missing-payload", _reference("payload.usda", payload=True), 3,
         ("payload.usda", "not found")),
    Case("missing-reference-process", _reference("nothere.usda"), 3, ("nothere.usda",),
         command="process", args=OUT),
    # ---- the job prim (exit 4) -----------------------------------------------------------
    Case("options-int", _job(**{"facedt:options": ("Int", 3)}), 4,
         ("/World/Job", "facedt:options", "not a string")),
    Case("options-bad-json", _job(**{"facedt:options": ("String", "{oops")}), 4,
         ("/World/Job", "not valid JSON")),
    Case("options-json-list", _job(**{"facedt:options": ("String", "[1, 2]")}), 4,
         ("/World/Job", "JSON object")),
    Case("options-unknown-key", _job(**{"facedt:options": ("String", '{"render.bogus": 1}')}),
         2, ("/World/Job", "facedt:options", "unknown option")),
    Case("source-as-attribute", _job(source=None, **{"facedt:source": ("String", SRC)}), 4,
         ("/World/Job", "facedt:source", "relationship")),
    Case("targets-as-attribute", _job(targets=None, **{"facedt:targets": ("String", TGT)}), 4,
         ("/World/Job", "facedt:targets", "relationship")),
    Case("two-sources", _job(**{"facedt:source": (None, [SRC, TGT])}), 4,
         ("/World/Job", "exactly one")),
    Case("front-bad-token", _job(**{"facedt:front": ("Token", "sideways")}), 4,
         ("/World/Job", "facedt:front")),
    Case("front-int", _job(**{"facedt:front": ("Int", 2)}), 4, ("/World/Job", "facedt:front")),
    Case("front-along-up-axis", _job(**{"facedt:front": ("Token", "+Y")}), 2,
         (SRC, "parallel to the up axis", "--front")),
    Case("front-along-up-axis-process", _job(**{"facedt:front": ("Token", "-Y")}), 2,
         (SRC, "parallel to the up axis"), command="process", args=OUT),
    Case("job-without-source", _job(source=None), 4, ("/World/Job", "names no source")),
    Case("job-without-targets", _job(targets=None), 4, ("/World/Job", "names no target")),
    Case("job-source-missing", _job(source="/World/Nope"), 4, ("/World/Nope", "not on the stage")),
    Case("two-jobs", _both(_job(), _edit(lambda s: s.DefinePrim("/World/Job2", "FaceDTJob"))),
         4, ("/World/Job2", "--source")),
    Case("job-schema-newer", _both(_job(), _edit(lambda s: s.GetPrimAtPath("/World/Job")
                                                  .CreateAttribute("facedt:schemaVersion",
                                                                   Sdf.ValueTypeNames.Int)
                                                  .Set(99))),
         4, ("/World/Job", "upgrade")),
    Case("schema-not-int", _edit(lambda s: s.GetPrimAtPath(TGT).CreateAttribute(
        "facedt:schemaVersion", Sdf.ValueTypeNames.String).Set("abc")), 4,
         (TGT, "not an integer")),
    Case("layer-schema-newer", lambda f: _layer_data(f, {"facedt": {"schemaVersion": 7}}), 4,
         ("shot.usda", "upgrade")),
    # ---- roles (exit 4) ------------------------------------------------------------------
    Case("source-flag-missing", _nothing, 4, ("/World/Nope", "not on the stage", "check"),
         args=("--source", "/World/Nope")),
    Case("target-flag-missing", _nothing, 4, ("/World/Gone", "not on the stage"),
         args=("--target", "/World/Gone")),
    Case("target-is-source", _nothing, 4, (SRC, "also listed as a target"),
         args=("--source", SRC, "--target", SRC)),
    Case("swapped-roles", _nothing, 4, (TGT, "swapped", f"--source {SRC}"),
         args=("--source", TGT, "--target", SRC)),
    Case("target-scope-without-mesh", _edit(lambda s: s.DefinePrim("/World/Empty", "Scope")),
         4, ("/World/Empty", "holds no Mesh"), args=("--target", "/World/Empty")),
    Case("target-holds-source", _nothing, 4, (SRC, "part of both"),
         args=("--source", SRC, "--target", "/World")),
    Case("ambiguous-sources", _edit(lambda s: _copy_source(s)), 4,
         ("/World/Src2/Face", "--source")),
    Case("only-source", _edit(lambda s: s.RemovePrim("/World/Tgt")), 4, ("--target",)),
    Case("source-without-shapes", _binding(lambda b, s: (
        b.GetBlendShapesAttr().Set(Vt.TokenArray([])),
        b.GetBlendShapeTargetsRel().SetTargets([]))), 4, (SRC, "nothing to transfer"),
        args=("--source", SRC, "--target", TGT)),
    Case("invalid-prim-path", _nothing, 4, ("not a path",), args=("--target", "not a path")),
    # ---- blend shapes (exit 4) -----------------------------------------------------------
    Case("names-targets-mismatch", _binding(lambda b, s: b.GetBlendShapesAttr().Set(
        Vt.TokenArray(["bulgeL", "bulgeR", "chin", "extra"]))), 4, (SRC, "fix the binding")),
    Case("missing-blendshape-target", _binding(lambda b, s: b.GetBlendShapeTargetsRel()
                                               .SetTargets([Sdf.Path(_shape("bulgeL")),
                                                            Sdf.Path(f"{SRC}/gone"),
                                                            Sdf.Path(_shape("chin"))])), 4,
         (f"{SRC}/gone", "not on the stage", "skel:blendShapeTargets")),
    Case("blendshape-target-not-a-shape", _binding(lambda b, s: b.GetBlendShapeTargetsRel()
                                                   .SetTargets([Sdf.Path(_shape("bulgeL")),
                                                                Sdf.Path("/World/Src/Skel"),
                                                                Sdf.Path(_shape("chin"))])),
         4, ("/World/Src/Skel", "not a BlendShape")),
    Case("dense-offsets-wrong-length", _blend(lambda bs, s: (
        bs.GetPointIndicesAttr().Block(),
        bs.GetOffsetsAttr().Set(Vt.Vec3fArray(10)))), 4,
        (_shape("bulgeL"), "offsets of bulgeL has 10 entries", "re-export")),
    Case("offsets-vs-pointindices", _blend(lambda bs, s: bs.GetOffsetsAttr().Set(
        Vt.Vec3fArray(3))), 4, (_shape("bulgeL"), "pointIndices")),
    Case("pointindices-out-of-range", _blend(lambda bs, s: bs.GetPointIndicesAttr().Set(
        Vt.IntArray([10 ** 6] * len(bs.GetOffsetsAttr().Get())))), 4,
        (_shape("bulgeL"), "pointIndices", "1000000")),
    Case("pointindices-negative", _blend(lambda bs, s: bs.GetPointIndicesAttr().Set(
        Vt.IntArray([-3] * len(bs.GetOffsetsAttr().Get())))), 4, (_shape("bulgeL"), "-3")),
    Case("offsets-nan", _blend(lambda bs, s: bs.GetOffsetsAttr().Set(Vt.Vec3fArray(
        [Gf.Vec3f(float("nan"), 0, 0)] * len(bs.GetOffsetsAttr().Get())))), 4,
        (_shape("bulgeL"), "NaN")),
    Case("offsets-inf", _blend(lambda bs, s: bs.GetOffsetsAttr().Set(Vt.Vec3fArray(
        [Gf.Vec3f(float("inf"), 0, 0)] * len(bs.GetOffsetsAttr().Get())))), 4,
        (_shape("bulgeL"), "infinite")),
    Case("inbetween-weight-nan", _blend(lambda bs, s: bs.GetInbetween("half").SetWeight(
        float("nan")), "chin"), 4, (_shape("chin"), "inbetween half of chin", "weight")),
    Case("inbetween-weight-one", _blend(lambda bs, s: bs.GetInbetween("half").SetWeight(1.0),
                                        "chin"), 4, (_shape("chin"), "neither 0 nor 1")),
    Case("inbetween-weight-zero", _blend(lambda bs, s: bs.GetInbetween("half").SetWeight(0.0),
                                         "chin"), 4, (_shape("chin"), "neither 0 nor 1")),
    Case("inbetween-weight-nan-process", _blend(lambda bs, s: bs.GetInbetween("half")
                                                .SetWeight(float("nan")), "chin"), 4,
         (_shape("chin"), "inbetween half of chin"), command="process", args=OUT),
    Case("inbetween-offsets-wrong-length", _blend(lambda bs, s: bs.GetInbetween("half")
                                                  .SetOffsets(Vt.Vec3fArray(2)), "chin"), 4,
         (_shape("chin"), "inbetween half offsets")),
    Case("normal-offsets-wrong-length", _blend(lambda bs, s: bs.GetNormalOffsetsAttr().Set(
        Vt.Vec3fArray(5))), 4, (_shape("bulgeL"), "normalOffsets")),
    Case("inbetween-weight-outside-strict", _blend(lambda bs, s: bs.GetInbetween("half")
                                                   .SetWeight(1.5), "chin"), 10,
         ("--strict",), args=("--strict",)),
    Case("point-cache-count-changes", _edit(lambda s: _bad_cache(s)), 4,
         (TGT, "point cache must keep its topology"), args=("--source", SRC, "--target", TGT)),
    # ---- mesh arrays (exit 5) ------------------------------------------------------------
    Case("target-points-empty", _edit(lambda s: _mesh(s).GetPointsAttr().Set(
        Vt.Vec3fArray())), 5, (TGT, "0 points", "author its points")),
    Case("target-points-empty-process", _edit(lambda s: _mesh(s).GetPointsAttr().Set(
        Vt.Vec3fArray())), 5, (TGT, "0 points"), command="process", args=OUT),
    Case("source-points-empty", _edit(lambda s: _mesh(s, SRC).GetPointsAttr().Set(
        Vt.Vec3fArray())), 5, (SRC, "0 points")),
    Case("two-points", _set_points(TGT, lambda p: p[:2]), 5, (TGT, "2 points")),
    Case("nan-point", _set_points(TGT, lambda p: _poke(p, 17, np.nan)), 5,
         (TGT, "point 17", "re-export")),
    Case("inf-points", _set_points(TGT, lambda p: _poke(_poke(p, 3, np.inf), 40, -np.inf)), 5,
         (TGT, "2 point(s)", "point 3, 40")),
    Case("index-out-of-range", _set_topology(indices=lambda c, i: _poke1(i, 5, 99999)), 5,
         (TGT, "99999", "re-export")),
    Case("index-negative", _set_topology(indices=lambda c, i: _poke1(i, 5, -2)), 5,
         (TGT, "-2")),
    Case("counts-sum-mismatch", _set_topology(counts=lambda c, i: list(c) + [4]), 5,
         (TGT, "faceVertexCounts sums to")),
    Case("counts-empty", _set_topology(counts=lambda c, i: [], indices=lambda c, i: []), 5,
         (TGT, "no faces")),
    Case("only-edges", _set_topology(counts=lambda c, i: [2] * (len(i) // 2),
                                     indices=lambda c, i: i[: 2 * (len(i) // 2)]), 5,
         (TGT, "3 or more vertices")),
    Case("collapsed-points", _set_points(TGT, lambda p: p * [1, 0, 0]), 5,
         (TGT, "every triangle", "zero area")),
    Case("zero-scale-parent", _edit(_zero_scale), 5, (TGT, "zero scale", "xformOp:scale")),
    Case("nan-transform", _edit(_nan_translate), 5, (TGT, "not a finite 4x4")),
    Case("flipped-winding", _set_topology(indices=_flip_every_other), 5,
         (TGT, "wound opposite ways", "Recalculate")),
    Case("flipped-winding-process", _set_topology(indices=_flip_every_other), 5,
         (TGT, "wound opposite ways"), command="process", args=OUT),
    Case("zero-area-triangle-strict", _set_topology(
        counts=lambda c, i: list(c) + [3], indices=lambda c, i: list(i) + [0, 0, 1]), 10,
         ("--strict",), args=("--strict",)),
    # ---- landmark ids (exit 4, bad JSON files exit 2) -----------------------------------
    Case("landmarks-string-array", _landmarks(Vt.StringArray(["a"] * 68), "StringArray"), 4,
         (TGT, "primvars:facedt:landmarks", "68 integer")),
    Case("landmarks-float-fraction", _landmarks(Vt.DoubleArray([0.7] + [1.0] * 67),
                                                "DoubleArray"), 4, (TGT, "0.7")),
    Case("landmarks-wrong-count", _landmarks(_ids(10)), 4, (TGT, "68 ids")),
    Case("landmarks-out-of-range", _landmarks(_ids(68, 10 ** 6)), 4, (TGT, "outside")),
    Case("landmarks-all-unused", _landmarks(Vt.IntArray([-1] * 68)), 4, (TGT, "every landmark")),
    Case("landmarks-below-minus-one", _landmarks(Vt.IntArray([-5] + list(range(67)))), 4,
         (TGT, "-5")),
    Case("landmarks-json-undecodable", _json("{not json"), 2,
         ("lm.json", "cannot be decoded"), command="process", args=OUT + LMJ),
    Case("landmarks-json-not-utf8", _json(b"\xff\xfe\x00garbage"), 2, ("lm.json",),
         command="process", args=OUT + LMJ),
    Case("landmarks-json-list", _json([1, 2, 3]), 2, ("lm.json", "map prim paths"),
         command="process", args=OUT + LMJ),
    Case("landmarks-json-missing", _nothing, 2, ("lm.json", "--landmarks-json"),
         command="process", args=OUT + LMJ),
    Case("landmarks-json-misspelt-prim", _json({"/World/Tgt/Fcae": list(range(68))}), 4,
         ("/World/Tgt/Fcae", "valid prims", TGT), command="process", args=OUT + LMJ),
    Case("landmarks-json-float-ids", _json({TGT: [0.7] + list(range(67))}), 4,
         (TGT, "0.7"), command="process", args=OUT + LMJ),
    Case("landmarks-json-wrong-count", _json({TGT: [1, 2, 3]}), 4, (TGT, "68 ids"),
         command="process", args=OUT + LMJ),
    Case("landmarks-json-strings", _json({TGT: ["a"] * 68}), 4, (TGT, "integers"),
         command="process", args=OUT + LMJ),
    # ---- authoring and the output folder (exit 9) ----------------------------------------
    Case("target-at-stage-root", _edit(_move_target_to_root), 9, ("/Loose", "SkelRoot"),
         args=("--source", SRC, "--target", "/Loose")),
    Case("target-at-stage-root-process", _edit(_move_target_to_root), 9, ("/Loose",),
         command="process", args=OUT + ("--source", SRC, "--target", "/Loose")),
    Case("target-has-source-shape-names", _edit(_target_shape_like_source), 9,
         (TGT, "chin", "existing_shapes=replace"), command="process",
         args=OUT + ("--source", SRC, "--target", TGT)),
    Case("outdir-is-a-file", _outdir("file"), 9, ("out", "choose another"), command="process",
         args=OUT, same_in_validate=False),
    Case("outdir-review-is-a-file", _outdir("review-file"), 9, ("review", "taken by a file"),
         command="process", args=OUT, same_in_validate=False),
    Case("outdir-report-is-a-folder", _outdir("report-folder"), 9,
         ("report.json", "taken by a folder"), command="process", args=OUT,
         same_in_validate=False),
    Case("outdir-wrapper-is-a-folder", _outdir("wrapper-folder"), 9,
         ("shot.facedt.usda", "taken by a folder"), command="process", args=OUT,
         same_in_validate=False),
    Case("outdir-under-a-file", _outdir("under-file"), 9, ("blocker", "is a file"),
         command="process", args=("-o", "{dir}/blocker/out"), same_in_validate=False),
    # ---- usage (exit 2) ------------------------------------------------------------------
    Case("set-unknown-option", _nothing, 2, ("render.bogus", "unknown option"),
         args=("--set", "render.bogus=1")),
    Case("set-bad-value", _nothing, 2, ("render.resolution",),
         args=("--set", "render.resolution=big")),
    Case("set-without-equals", _nothing, 2, ("KEY=VALUE",), args=("--set", "oops")),
    Case("front-flag-bogus", _nothing, 2, ("sideways",), command="process",
         args=OUT + ("--front", "sideways"), same_in_validate=False),
    # ---- odd but fine: exit 0 with a warning naming the prim -----------------------------
    Case("inbetween-weight-outside", _blend(lambda bs, s: bs.GetInbetween("half")
                                            .SetWeight(1.5), "chin"), 0, (),
         warn_rule="blend-shapes"),
    Case("zero-area-triangle", _set_topology(counts=lambda c, i: list(c) + [3],
                                             indices=lambda c, i: list(i) + [0, 0, 1]), 0, (),
         warn_rule="mesh-degenerate-triangles"),
    Case("collapsed-edges-target", _set_points(TGT, lambda p: _collapse(p)), 0, (),
         command="process", args=OUT, warn_rule="mesh-degenerate-triangles"),
    Case("collapsed-edges-source", _set_points(SRC, lambda p: _collapse(p)), 0, (),
         command="process", args=OUT, warn_rule="mesh-degenerate-triangles"),
    Case("one-flipped-polygon", _set_topology(indices=lambda c, i: _flip_first(c, i)), 0, (),
         warn_rule="mesh-winding"),
    Case("target-by-internal-reference", _edit(lambda st: st.DefinePrim("/World/Tgt2")
                                               .GetReferences().AddInternalReference("/World/Tgt")),
         0, (), command="process", args=OUT + ("--source", SRC, "--target", "/World/Tgt2/Face")),
    Case("source-blend-shapes-unbound", _edit(_unbind_source), 4,
         (SRC, "skel:blendShapes does not list", "bind them"),
         args=("--source", SRC, "--target", TGT)),
    Case("target-points-at-frame-one-only", _edit(_points_at_frame_one_only), 0, (),
         command="process", args=OUT),
    Case("source-binding-without-its-api", _edit(lambda st: st.GetRootLayer().GetPrimAtPath(SRC)
                                                 .ClearInfo("apiSchemas")),
         0, (), command="process", args=OUT, warn_rule="blend-shapes"),
]


def _collapse(p):
    """Five vertices moved onto a sixth: collapsed edges, zero-area triangles around them (the
    solve could not factor its normal equations before they were welded)."""
    p = np.array(p)
    p[41:46] = p[40]
    return p


def _flip_first(c, i):
    i = np.array(i)
    s0 = int(c[0])
    i[:s0] = i[:s0][::-1]
    return i


def _poke(p, k, value):
    p = np.array(p)
    p[k, 0] = value
    return p


def _poke1(i, k, value):
    i = np.array(i)
    i[k] = value
    return i


def _layer_data(folder: Path, data: dict):
    layer = Sdf.Layer.FindOrOpen(str(folder / "shot.usda"))
    layer.customLayerData = data
    layer.Save()


def _copy_source(stage):
    Sdf.CopySpec(stage.GetRootLayer(), "/World/Src", stage.GetRootLayer(), "/World/Src2")
    # the copy's binding still points at /World/Src's shapes: retarget it to its own
    b = UsdSkel.BindingAPI(stage.GetPrimAtPath("/World/Src2/Face"))
    b.GetBlendShapeTargetsRel().SetTargets(
        [Sdf.Path(str(p).replace("/World/Src/", "/World/Src2/"))
         for p in b.GetBlendShapeTargetsRel().GetTargets()])


def _bad_cache(stage):
    attr = _mesh(stage).GetPointsAttr()
    pts = attr.Get()
    attr.Set(pts, Usd.TimeCode(1))
    attr.Set(Vt.Vec3fArray(list(pts)[:-5]), Usd.TimeCode(2))


def copy_base(base: Path, folder: Path) -> None:
    shutil.copytree(base, folder, dirs_exist_ok=True)
