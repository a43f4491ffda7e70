"""A target split along a seam (coincident, unwelded vertices) transfers like the welded one.

The split copy of the target duplicates every vertex its two halves share; the tool must weld
it for the solve, say so, and give both copies the welded result (issue 13: the unwelded case
came out with exit 0, 15 % median error and still regions moving)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facedt_usd import api
from tests.test_pipeline import make_shot

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom, UsdSkel, Vt  # noqa: E402


def dense_shapes(wrapper: str, prim: str) -> dict:
    stage = Usd.Stage.Open(wrapper)
    mesh = stage.GetPrimAtPath(prim)
    n = len(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
    b = UsdSkel.BindingAPI(mesh)
    out = {}
    for name, path in zip(b.GetBlendShapesAttr().Get(), b.GetBlendShapeTargetsRel().GetTargets()):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        off = np.asarray(bs.GetOffsetsAttr().Get(), np.float64)
        idx = bs.GetPointIndicesAttr().Get()
        full = np.zeros((n, 3))
        if idx is None or not bs.GetPointIndicesAttr().HasAuthoredValue():
            full[:] = off
        else:
            full[np.asarray(idx)] = off
        out[str(name)] = full
    return out


def split_target(shot, prim="/World/Tgt/Face"):
    stage = Usd.Stage.Open(str(shot))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(prim))
    pts = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    right = np.array([pts[idx[s:s + c]][:, 0].mean() > 0 for s, c in zip(starts, counts)])
    on_right = np.zeros(len(pts), bool)
    on_left = np.zeros(len(pts), bool)
    for s, c, r in zip(starts, counts, right):
        (on_right if r else on_left)[idx[s:s + c]] = True
    shared = np.flatnonzero(on_right & on_left)
    copy_of = {int(v): len(pts) + k for k, v in enumerate(shared)}
    new_idx = idx.copy()
    for s, c, r in zip(starts, counts, right):
        if r:
            new_idx[s:s + c] = [copy_of.get(int(v), int(v)) for v in idx[s:s + c]]
    orig = np.concatenate([np.arange(len(pts)), shared])
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts[orig].astype(np.float32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(new_idx.astype(np.int32)))
    stage.GetRootLayer().Save()
    return orig, len(shared)


def test_unwelded_target_is_welded_for_the_solve_and_both_copies_get_the_result(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    welded = make_shot(tmp_path / "a")
    split = make_shot(tmp_path / "b")
    orig, n_dup = split_target(split)
    assert n_dup > 20
    opts = {"output.review": False}
    ra = api.process(str(welded), str(tmp_path / "oa"), options=opts)
    rb = api.process(str(split), str(tmp_path / "ob"), options=opts)
    assert rb.exit_code == 0
    seam = [f for f in rb.findings if f.stage == "mesh-unwelded-seam"]
    assert seam and seam[0].severity == "warning" and seam[0].prim == "/World/Tgt/Face"
    assert f"{n_dup} pairs" in seam[0].message
    a = dense_shapes(str(tmp_path / "oa" / ra.outputs["wrapper"]), "/World/Tgt/Face")
    b = dense_shapes(str(tmp_path / "ob" / rb.outputs["wrapper"]), "/World/Tgt/Face")
    assert a.keys() == b.keys()
    for name in a:
        peak = np.linalg.norm(a[name], axis=1).max()
        # every vertex of the split target, copies included, moves as its welded original
        err = np.linalg.norm(b[name] - a[name][orig], axis=1).max()
        assert err <= 1e-5 * peak, (name, err, peak)
        still = np.linalg.norm(a[name], axis=1)[orig] == 0
        assert np.abs(b[name][still]).max() <= 1e-5 * peak
    # landmark ids given as a JSON on the split mesh, some on the copies: the same result
    stage = Usd.Stage.Open(str(split))
    ids = np.asarray(UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Tgt/Face"))
                     .GetPrimvar("facedt:landmarks").Get())
    copy = {int(o): k for k, o in enumerate(orig) if k >= len(orig) - n_dup}
    moved = [copy.get(int(i), int(i)) for i in ids]
    assert moved != ids.tolist()
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({"/World/Tgt/Face": moved}))
    rc = api.process(str(split), str(tmp_path / "oc"), options=opts, landmarks_json=str(lm))
    c = dense_shapes(str(tmp_path / "oc" / rc.outputs["wrapper"]), "/World/Tgt/Face")
    for name in a:
        np.testing.assert_allclose(c[name], b[name], atol=1e-6)


def test_review_of_a_welded_target_draws_every_shape(tmp_path):
    """The review draws the faces the solve ran on: a target welded along its seam gets its
    shape images (offsets in the welded numbering, not the input's)."""
    split = make_shot(tmp_path)
    split_target(split)
    rep = api.process(str(split), str(tmp_path / "out"),
                      options={"output.review_tile": 96})
    assert rep.exit_code == 0
    shapes = rep.targets["/World/Tgt/Face"]["shapes"]
    assert shapes and all((tmp_path / "out" / s["review_png"]).is_file()
                          for s in shapes.values())
