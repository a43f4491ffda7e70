import hashlib

import numpy as np
import pytest

from facedt_usd.errors import InputError, JobError, MeshError
from facedt_usd.usd.read import read_job


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_skel_source_dense_sparse_inbetweens(fixtures):
    job = read_job(fixtures / "skel_basic.usda")
    src = job.source
    assert src.prim_path == "/World/Src/Face"
    assert [t.prim_path for t in job.targets] == ["/World/Tgt/Face"]
    names = [s.name for s in src.blend_shapes]
    assert names == ["dense", "sparse", "ib"]
    dense, sparse, ib = src.blend_shapes
    n = len(src.points)
    assert dense.point_indices is None and dense.normal_offsets.shape == (n, 3)
    assert list(sparse.point_indices) == [5, 6, 9]
    assert np.count_nonzero(np.abs(sparse.offsets).sum(1)) == 3
    np.testing.assert_allclose(sparse.offsets[6], [0, 0.1, 0.2], atol=1e-7)
    assert sorted(i.weight for i in ib.inbetweens) == pytest.approx([-0.3, 0.5, 1.5])
    half = next(i for i in ib.inbetweens if i.name == "half")
    np.testing.assert_allclose(half.offsets[15], [0, 0, -0.7], atol=1e-7)
    assert job.up_axis == "Y" and job.meters_per_unit == pytest.approx(0.01)
    assert job.time_codes == (1.0, 4.0, 24.0)
    assert job.targets[0].face_vertex_counts.tolist() == [3] * 32


def test_job_prim_and_flags(fixtures):
    job = read_job(fixtures / "skel_job.usda")
    assert job.job_prim == "/World/Job"
    assert job.options == {"render.resolution": 256}
    assert job.front == "+Z"
    assert [t.prim_path for t in job.targets] == ["/World/Tgt/Face"]
    job2 = read_job(fixtures / "skel_job.usda", targets=["/World/Tgt2/Face"])
    assert [t.prim_path for t in job2.targets] == ["/World/Tgt2/Face"]


def test_zup_world_transform(fixtures):
    job = read_job(fixtures / "zup.usda")
    assert job.up_axis == "Z" and job.meters_per_unit == 1.0
    l2w = job.targets[0].local_to_world
    np.testing.assert_allclose(l2w[3, :3], [10, 0, 0])  # row-vector convention
    rot = job.source.local_to_world[:3, :3]
    np.testing.assert_allclose(np.array([0, 1, 0]) @ rot, [0, 0, 1], atol=1e-6)


@pytest.mark.parametrize("name", ["composed.usda", "composed.usdz"])
def test_composed_reference_sublayer_payload_variant(fixtures, name):
    before = {p.name: digest(p) for p in fixtures.iterdir()}
    job = read_job(fixtures / name)
    assert job.source.prim_path == "/World/Char/Src/Face"
    assert len(job.source.blend_shapes) == 3
    assert [t.prim_path for t in job.targets] == ["/World/Other/Payloaded/Geo/Face"]
    assert before == {p.name: digest(p) for p in fixtures.iterdir()}  # inputs never written


def test_usdz_fixture_is_byte_stable(fixtures):
    """make_fixtures.py fixes the zip timestamps: regenerating gives the same bytes."""
    import zipfile

    with zipfile.ZipFile(fixtures / "composed.usdz") as z:
        assert z.testzip() is None
        assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_instance_proxy_target(fixtures):
    job = read_job(fixtures / "instanced.usda")
    assert [t.prim_path for t in job.targets] == ["/World/Inst/Geo/Face"]
    assert len(job.targets[0].points) == 16


def test_expression_mesh_set(fixtures):
    job = read_job(fixtures / "expressions.usda")
    names = [s.name for s in job.source.blend_shapes]
    assert names == ["smile", "frown"]
    smile = job.source.blend_shapes[0]
    assert smile.offsets[0, 2] == pytest.approx(0.1) and smile.offsets[1, 2] == 0
    # found by topology match without the job's rel too
    job2 = read_job(fixtures / "expressions.usda", source="/World/Src/Neutral",
                    targets=["/World/Tgt/Face"])
    assert [s.name for s in job2.source.blend_shapes] == names


def test_point_cache(fixtures):
    job = read_job(fixtures / "pointcache.usda")
    times, pts = job.source.time_samples
    assert times.tolist() == [1.0, 2.0, 3.0] and pts.shape == (3, 16, 3)
    np.testing.assert_allclose(pts[2] - pts[0], np.tile([0, 0, 0.1], (16, 1)), atol=1e-6)
    # the authored default (the rest pose) wins over the samples
    np.testing.assert_allclose(job.source.points, pts[0] - [0, 0, 0.05], atol=1e-6)


@pytest.mark.parametrize("name,exc,words", [
    ("bad_missing_prim.usda", JobError, "/World/Nope"),
    ("bad_ambiguous.usda", JobError, "/World/Src2/Face"),
    ("bad_two_jobs.usda", JobError, "/World/Job2"),
    ("bad_not_mesh.usda", JobError, "not a Mesh"),
    ("bad_no_triangles.usda", MeshError, "/World/Tgt/Face"),
    ("bad_only_source.usda", JobError, "--target"),
    ("bad_corrupted.usda", InputError, "bad_corrupted.usda"),
    ("bad_corrupted.usdc", InputError, "bad_corrupted.usdc"),
    ("bad_not_usd.txt", InputError, "not a USD file"),
    ("does_not_exist.usda", InputError, "not found"),
])
def test_bad_inputs(fixtures, name, exc, words):
    with pytest.raises(exc) as info:
        read_job(fixtures / name)
    assert words in str(info.value)


def test_flags_resolve_two_jobs_and_missing_flag_prim(fixtures):
    job = read_job(fixtures / "bad_two_jobs.usda", source="/World/Src/Face",
                   targets=["/World/Tgt/Face"])
    assert job.source.prim_path == "/World/Src/Face"
    with pytest.raises(JobError, match="/World/Missing"):
        read_job(fixtures / "skel_basic.usda", targets=["/World/Missing"])


def _winding_test_stage(fixtures, tmp_path, name, orientation=None, mirror=False,
                        reverse=False):
    """skel_basic.usda's target with its orientation and/or a mirroring scale authored, its
    polygons optionally stored reversed."""
    from pxr import Usd, UsdGeom, Vt

    src = Usd.Stage.Open(str(fixtures / "skel_basic.usda")).Flatten()
    stage = Usd.Stage.Open(src)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Tgt/Face"))
    if reverse:
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
        idx = np.array(mesh.GetFaceVertexIndicesAttr().Get())
        starts = np.cumsum(counts) - counts
        rev = np.concatenate([idx[s:s + c][::-1] for s, c in zip(starts, counts)])
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray([int(i) for i in rev]))
    if orientation:
        mesh.GetOrientationAttr().Set(orientation)
    if mirror:
        UsdGeom.Xformable(stage.GetPrimAtPath("/World/Tgt")).AddScaleOp(
            opSuffix="mirror").Set((-1.0, 1.0, 1.0))
    path = tmp_path / f"{name}.usda"
    stage.GetRootLayer().Export(str(path))
    return path


def _world_outward(face):
    """Share of the face's triangles whose winding normal in world space points away from its
    centre (a closed, convex-ish fixture: 1 when wound outwards as drawn)."""
    from facedt_usd.mesh import FaceMesh

    m = FaceMesh(face.points, face.face_vertex_counts, face.face_vertex_indices)
    w = m.points @ face.local_to_world[:3, :3] + face.local_to_world[3, :3]
    a, b, c = (w[m.triangles[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    return float(((n * ((a + b + c) / 3 - w.mean(0))).sum(1) > 0).mean())


def test_left_handed_and_mirrored_meshes_are_read_front_side_out(tmp_path, fixtures):
    """USD draws a ``leftHanded`` mesh's clockwise side, and a renderer flips the winding of a
    mesh under a mirroring transform (the side drawn is the surface's own, mirrored with it):
    each is read with its polygons reversed, so that counter-clockwise in world space is the
    side USD draws as the front (the review and the lid visibility cull by it); both at once
    cancel. Here every variant's drawn side is the fixture's outside. Polygon numbering and ids
    are kept."""
    plain = read_job(fixtures / "skel_basic.usda").targets[0]
    assert _world_outward(plain) > 0.9
    cases = {"left": dict(orientation="leftHanded", reverse=True),
             "mirror": dict(mirror=True),
             "both": dict(orientation="leftHanded", reverse=True, mirror=True)}
    for name, kw in cases.items():
        face = read_job(_winding_test_stage(fixtures, tmp_path, name, **kw)).targets[0]
        assert _world_outward(face) > 0.9, name
        np.testing.assert_array_equal(face.face_vertex_counts, plain.face_vertex_counts)
    left = read_job(_winding_test_stage(fixtures, tmp_path, "left2",
                                        orientation="leftHanded", reverse=True)).targets[0]
    np.testing.assert_array_equal(left.face_vertex_indices, plain.face_vertex_indices)


def test_hole_polygons_are_left_out(fixtures, tmp_path):
    """``holeIndices`` polygons are not drawn by USD: they are not part of the face's surface
    (an eye opening cut that way is an opening); the other polygons and every vertex id stay."""
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.Open(Usd.Stage.Open(str(fixtures / "skel_basic.usda")).Flatten())
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Tgt/Face"))
    mesh.GetHoleIndicesAttr().Set(Vt.IntArray([0, 5, 99999]))  # out of range: ignored
    path = tmp_path / "holes.usda"
    stage.GetRootLayer().Export(str(path))
    plain = read_job(fixtures / "skel_basic.usda").targets[0]
    face = read_job(path).targets[0]
    assert len(face.face_vertex_counts) == len(plain.face_vertex_counts) - 2
    counts = plain.face_vertex_counts
    starts = np.cumsum(counts) - counts
    keep = [k for k in range(len(counts)) if k not in (0, 5)]
    want = np.concatenate([plain.face_vertex_indices[starts[k]:starts[k] + counts[k]]
                           for k in keep])
    np.testing.assert_array_equal(face.face_vertex_indices, want)
    assert len(face.points) == len(plain.points)
    mesh.GetHoleIndicesAttr().Set(Vt.IntArray(list(range(len(counts)))))
    stage.GetRootLayer().Export(str(path))
    with pytest.raises(MeshError, match="every polygon is listed in holeIndices"):
        read_job(path)


def test_face_subsets_name_a_one_mesh_faces_parts(fixtures, tmp_path):
    """A face exported as one mesh keeps its parts' names in its face GeomSubsets (material
    bindings): every vertex gets its polygons' subset name (the materialBind family first,
    a bad face index skipped), and the transfer's piece names are those (pieces.py: hair)."""
    from pxr import Usd, UsdGeom, Vt

    from facedt_usd.pipeline import _part_labels

    stage = Usd.Stage.Open(Usd.Stage.Open(str(fixtures / "skel_basic.usda")).Flatten())
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Tgt/Face"))
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    idx = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.cumsum(counts) - counts
    lash = [0, 1, 99999]  # out of range: skipped
    UsdGeom.Subset.CreateGeomSubset(mesh, "Skin", UsdGeom.Tokens.face,
                                    Vt.IntArray(list(range(2, len(counts)))), "materialBind")
    UsdGeom.Subset.CreateGeomSubset(mesh, "Eyelashes", UsdGeom.Tokens.face,
                                    Vt.IntArray(lash), "materialBind")
    UsdGeom.Subset.CreateGeomSubset(mesh, "Other", UsdGeom.Tokens.face,
                                    Vt.IntArray(list(range(len(counts)))), "grouping")
    path = tmp_path / "subsets.usda"
    stage.GetRootLayer().Export(str(path))
    face = read_job(path).targets[0]
    lash_v = np.unique(np.concatenate([idx[starts[k]:starts[k] + counts[k]] for k in (0, 1)]))
    rest_v = np.unique(np.concatenate([idx[starts[k]:starts[k] + counts[k]]
                                       for k in range(2, len(counts))]))
    labels = _part_labels(face)
    assert set(labels[np.setdiff1d(lash_v, rest_v)]) == {"Eyelashes"}
    # a vertex both subsets use takes the later one in path order (/World/Tgt/Face/Skin)
    assert set(labels[rest_v]) == {"Skin"}
    assert read_job(fixtures / "skel_basic.usda").targets[0].subsets is None
    assert _part_labels(read_job(fixtures / "skel_basic.usda").targets[0]) is None


def test_the_automatic_job_takes_no_proxy_or_hidden_mesh_as_a_target(fixtures, tmp_path):
    """An asset's proxy copy and a hidden helper beside the target are not targets of the
    automatic job (a renderer draws the render meshes or the proxies, never both)."""
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.Open(Usd.Stage.Open(str(fixtures / "skel_basic.usda")).Flatten())
    layer = stage.GetRootLayer()
    for name, purpose, hidden in (("TgtProxy", "proxy", False), ("Helper", None, True)):
        UsdGeom.Xform.Define(stage, f"/World/{name}")
        Sdf.CopySpec(layer, "/World/Tgt/Face", layer, f"/World/{name}/Face")
        img = UsdGeom.Imageable(stage.GetPrimAtPath(f"/World/{name}/Face"))
        mesh = UsdGeom.Mesh(img.GetPrim())
        pts = np.array(mesh.GetPointsAttr().Get()) * 1.1  # not the target's exact points
        mesh.GetPointsAttr().Set(pts.tolist())
        if purpose:
            img.GetPurposeAttr().Set(purpose)
        if hidden:
            img.MakeInvisible()
    path = tmp_path / "proxies.usda"
    layer.Export(str(path))
    job = read_job(path)
    assert [t.prim_path for t in job.targets] == ["/World/Tgt/Face"]


def _skinned_stage(tmp_path, under_skel_root=True):
    """Two meshes skinned to one joint: ``Face`` with its points in a space its
    ``geomBindTransform`` (scale 0.1, turned 90° about +X, moved) takes back and its prim moved
    by a transform UsdSkel ignores, ``Eye`` with none (G the identity); the Skeleton prim moved
    and turned; rest pose = bind pose. ``under_skel_root`` False: the group a plain Xform, so
    that nothing skins them."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.CreateNew(str(tmp_path / "skinned.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = (UsdSkel.Root if under_skel_root else UsdGeom.Xform).Define(stage, "/Char")
    UsdGeom.Xformable(root).AddTranslateOp().Set(Gf.Vec3d(1.0, 2.0, 3.0))
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Rig")
    UsdGeom.Xformable(skel).AddRotateYOp().Set(30.0)
    skel.CreateJointsAttr(Vt.TokenArray(["head"]))
    bind = Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(0.0, 5.0, 0.0))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([bind]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([bind]))
    g = (Gf.Matrix4d(1.0).SetScale(0.1)
         * Gf.Matrix4d(1.0).SetRotate(Gf.Rotation(Gf.Vec3d(1, 0, 0), 90.0)))
    g.SetTranslateOnly(Gf.Vec3d(0.0, 0.0, 7.0))
    rng = np.random.default_rng(3)
    for name, own in (("Face", g), ("Eye", None)):
        mesh = UsdGeom.Mesh.Define(stage, f"/Char/{name}")
        mesh.AddTranslateOp().Set(Gf.Vec3d(10.0, 0.0, 0.0))
        pts = rng.normal(size=(6, 3)).astype(np.float32)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3, 3, 3, 3]))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 0, 2, 3, 3, 4, 5, 1, 4, 2]))
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        binding.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray([0] * 6))
        binding.CreateJointWeightsPrimvar(False, 1).Set(Vt.FloatArray([1.0] * 6))
        if own is not None:
            binding.CreateGeomBindTransformAttr().Set(own)
    stage.GetRootLayer().Save()
    return stage


def _drawn(stage, path):
    """(n, 3) world points of ``path`` as UsdSkel draws them (baked, on a copy in memory)."""
    from pxr import Usd, UsdGeom, UsdSkel

    copy = Usd.Stage.Open(stage.GetRootLayer().identifier)
    copy.SetEditTarget(Usd.EditTarget(copy.GetSessionLayer()))
    UsdSkel.BakeSkinning(copy.Traverse())
    prim = copy.GetPrimAtPath(path)
    m = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    return np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(), np.float64) @ m[:3, :3] + m[3, :3]


@pytest.mark.parametrize("skinned", [True, False], ids=["under-skel-root", "not-skinned"])
def test_skinned_meshes_are_read_where_usdskel_draws_them(tmp_path, skinned):
    """A skinned mesh's rest is ``points · geomBindTransform · skeleton-to-world``: the prim's
    own transform is UsdSkel's to ignore (an export that writes the prim at the identity and
    the units or up axis into the bind transform is read at the size and turn every viewer
    shows). Without a SkelRoot nothing skins the meshes and their transforms are read."""
    from pxr import Usd, UsdGeom

    from facedt_usd.usd.read import read_face

    stage = _skinned_stage(tmp_path, skinned)
    for path in ("/Char/Face", "/Char/Eye"):
        face = read_face(stage, path)
        world = face.points @ face.local_to_world[:3, :3] + face.local_to_world[3, :3]
        if skinned:
            np.testing.assert_allclose(world, _drawn(stage, path), atol=1e-5)
        else:
            prim = stage.GetPrimAtPath(path)
            m = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(
                Usd.TimeCode.Default()))
            np.testing.assert_allclose(face.local_to_world, m, atol=1e-12)
    both = read_face(stage, "/Char")  # a face of the two prims, merged in /Char's space
    world = both.points @ both.local_to_world[:3, :3] + both.local_to_world[3, :3]
    if skinned:
        np.testing.assert_allclose(world, np.concatenate(
            [_drawn(stage, "/Char/Eye"), _drawn(stage, "/Char/Face")]), atol=1e-5)


def test_transforms_written_as_time_samples_alone_are_read_at_their_first_sample(tmp_path):
    """USD gives an op with time samples and no default value no value at the default time
    (the identity in its place): a head whose group is keyed at scale 0.5 and a turn (frames
    1-3, as an animated export writes it) is read as at its first sample, as its points are;
    an op with a default keeps it, a prim that resets the transform stack drops its parents."""
    from pxr import Gf, Usd, UsdGeom

    from facedt_usd.usd.read import read_face

    stage = Usd.Stage.CreateNew(str(tmp_path / "keyed.usda"))
    top = UsdGeom.Xform.Define(stage, "/Shot")
    top.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.0, 0.0))
    group = UsdGeom.Xform.Define(stage, "/Shot/Char")
    turn, scale = group.AddRotateXYZOp(), group.AddScaleOp()
    for t in (1.0, 2.0, 3.0):
        turn.Set(Gf.Vec3f(0.0, 10.0 * t, 0.0), t)
        scale.Set(Gf.Vec3f(0.5), t)
    pts = np.random.default_rng(5).normal(size=(6, 3))
    for name, reset in (("Face", False), ("Loose", True)):
        mesh = UsdGeom.Mesh.Define(stage, f"/Shot/Char/{name}")
        mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
        mesh.CreateFaceVertexCountsAttr([3, 3, 3, 3])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 0, 2, 3, 3, 4, 5, 1, 4, 2])
        mesh.AddTranslateOp().Set(Gf.Vec3d(2.0, 0.0, 0.0))
        if reset:
            mesh.SetResetXformStack(True)
    stage.GetRootLayer().Save()
    first = UsdGeom.XformCache(Usd.TimeCode(1.0))
    face = read_face(stage, "/Shot/Char/Face")
    want = np.array(first.GetLocalToWorldTransform(stage.GetPrimAtPath("/Shot/Char/Face")))
    np.testing.assert_allclose(face.local_to_world, want, atol=1e-12)
    assert abs(np.cbrt(np.linalg.det(face.local_to_world[:3, :3])) - 0.5) < 1e-9
    loose = read_face(stage, "/Shot/Char/Loose")
    np.testing.assert_allclose(loose.local_to_world[3, :3], [2.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(loose.local_to_world[:3, :3], np.eye(3), atol=1e-12)
