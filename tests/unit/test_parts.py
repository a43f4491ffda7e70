"""facedt_usd.parts: merging part meshes into one face and splitting results back (pure)."""

import numpy as np
import pytest

from facedt_usd.errors import JobError
from facedt_usd.job import BlendShapeData, FaceInput, Inbetween, ShapeResult, TargetResult
from facedt_usd.mesh import triangulate, vertex_normals
from facedt_usd.parts import merge_parts, split_ids, split_result, transform_points


def box(centre, size):
    """A closed quad box: points (8, 3), counts, indices."""
    c = np.asarray(centre, float)
    pts = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float) - 0.5
    pts = pts * size + c
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return pts, np.full(6, 4), np.asarray(quads).ravel()


def affine(rng, mirror=False):
    """(4, 4) row-vector transform: rotation, non-uniform scale, translation."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    s = np.diag(rng.uniform(0.5, 2.0, 3) * ([-1, 1, 1] if mirror else 1))
    m = np.eye(4)
    m[:3, :3] = s @ q
    m[3, :3] = rng.normal(size=3)
    return m


def normal_offsets(pts, counts, idx, off):
    tris = triangulate(counts, idx, len(pts))[0]
    return vertex_normals(pts + off, tris) - vertex_normals(pts, tris)


@pytest.fixture
def parts():
    rng = np.random.default_rng(3)
    out = []
    for k, (name, mirror) in enumerate((("skin", False), ("eyeL", True), ("eyeR", False))):
        pts, c, i = box((k, 0, 0), 1.0 + 0.2 * k)
        n = len(pts)
        shapes = []
        if name != "eyeR":  # eyeR lacks "smile": zeros there
            off = rng.normal(0, 0.1, (n, 3))
            shapes.append(BlendShapeData("smile", f"/C/{name}/smile", off,
                                         normal_offsets=normal_offsets(pts, c, i, off),
                                         inbetweens=(Inbetween("half", 0.5, 0.4 * off),)))
        look = rng.normal(0, 0.1, (n, 3))
        look[:3] = 0
        shapes.append(BlendShapeData("look", f"/C/{name}/look", look,
                                     point_indices=np.arange(3, n)))
        lm = np.full(68, -1)
        if name == "skin":
            lm[:5] = [0, 1, 2, 3, 4]
        if name == "eyeL":
            lm[36] = 7
        times = np.array([1.0, 2.0])
        ts = (times, np.stack([pts, pts + 0.1 * k])) if name != "eyeR" else None
        out.append(FaceInput(f"/C/{name}", pts, c, i, local_to_world=affine(rng, mirror),
                             blend_shapes=tuple(shapes), landmarks=lm if name != "eyeR" else None,
                             time_samples=ts))
    return out


def test_merge_layout_points_shapes_landmarks(parts):
    rng = np.random.default_rng(9)
    r2w = affine(rng)
    m = merge_parts(parts, "/C", r2w)
    assert m.prim_path == "/C" and m.name == "C"
    assert [p[:3] for p in m.parts] == [("/C/skin", 0, 8), ("/C/eyeL", 8, 8), ("/C/eyeR", 16, 8)]
    np.testing.assert_allclose(m.local_to_world, r2w)
    # points in the root's space: same world positions
    for part, (_, s0, n, p2r) in zip(parts, m.parts):
        np.testing.assert_allclose(transform_points(m.points[s0:s0 + n], r2w),
                                   transform_points(part.points, part.local_to_world),
                                   atol=1e-12)
        np.testing.assert_allclose(p2r, part.local_to_world @ np.linalg.inv(r2w), atol=1e-12)
    assert m.face_vertex_indices.max() == 23 and len(m.face_vertex_counts) == 18
    assert [s.name for s in m.blend_shapes] == ["smile", "look"]
    smile, look = m.blend_shapes
    assert not smile.offsets[16:].any()  # missing on eyeR
    assert [(ib.name, ib.weight) for ib in smile.inbetweens] == [("half", 0.5)]
    assert smile.point_indices is None
    np.testing.assert_array_equal(look.point_indices,
                                  np.concatenate([np.arange(3, 8) + s for s in (0, 8, 16)]))
    # normal offsets land on the merged mesh's own normals
    np.testing.assert_allclose(
        smile.normal_offsets[:16],
        normal_offsets(m.points, m.face_vertex_counts, m.face_vertex_indices,
                       smile.offsets)[:16], atol=1e-9)
    assert m.landmarks[:5].tolist() == [0, 1, 2, 3, 4] and m.landmarks[36] == 15
    assert (m.landmarks[5:36] == -1).all()
    times, pts = m.time_samples
    assert times.tolist() == [1.0, 2.0] and pts.shape == (2, 24, 3)
    np.testing.assert_allclose(pts[1, 16:], m.points[16:])  # static part held at rest


def test_split_round_trip(parts):
    m = merge_parts(parts, "/C", affine(np.random.default_rng(2)))
    shapes = tuple(ShapeResult(s.name, s.offsets, s.inbetweens, s.normal_offsets)
                   for s in m.blend_shapes)
    res = TargetResult("/C", shapes, landmarks=m.landmarks, source_landmarks=np.arange(68),
                       source_prim="/S", closest_source_vertex=np.arange(24),
                       correspondence_distance=np.ones(24, np.float32),
                       time_samples=m.time_samples)
    out = split_result(res, m)
    assert [r.prim_path for r in out] == ["/C/skin", "/C/eyeL", "/C/eyeR"]
    for part, r, (_, s0, n, p2r) in zip(parts, out, m.parts):
        want = {s.name: s for s in part.blend_shapes}
        assert [s.name for s in r.shapes] == [s.name for s in part.blend_shapes]  # zero dropped
        for s in r.shapes:
            np.testing.assert_allclose(s.offsets, want[s.name].offsets, atol=1e-12)
            for a, b in zip(s.inbetweens, want[s.name].inbetweens):
                np.testing.assert_allclose(a.offsets, b.offsets, atol=1e-12)
            if want[s.name].normal_offsets is not None:
                np.testing.assert_allclose(s.normal_offsets, want[s.name].normal_offsets,
                                           atol=1e-9)
        np.testing.assert_array_equal(r.closest_source_vertex, np.arange(s0, s0 + n))
        scale = np.cbrt(abs(np.linalg.det(np.linalg.inv(p2r)[:3, :3])))
        np.testing.assert_allclose(r.correspondence_distance, scale, rtol=1e-6)
        assert r.source_prim == "/S" and r.source_landmarks.tolist() == list(range(68))
        times, pts = r.time_samples
        np.testing.assert_allclose(pts[0], part.points, atol=1e-12)
        if part.time_samples is not None:
            np.testing.assert_allclose(pts, part.time_samples[1], atol=1e-12)
    assert out[0].landmarks[:5].tolist() == [0, 1, 2, 3, 4] and out[0].landmarks[36] == -1
    assert out[1].landmarks[36] == 7 and (np.delete(out[1].landmarks, 36) == -1).all()
    assert (out[2].landmarks == -1).all()


def test_split_ids_and_single_result_passthrough(parts):
    m = merge_parts(parts, "/C", np.eye(4))
    ids = split_ids(np.array([-1, 0, 7, 8, 23]), m)
    assert ids["/C/skin"].tolist() == [-1, 0, 7, -1, -1]
    assert ids["/C/eyeL"].tolist() == [-1, -1, -1, 0, -1]
    assert ids["/C/eyeR"].tolist() == [-1, -1, -1, -1, 7]
    lone = parts[0]
    res = TargetResult(lone.prim_path, (), np.full(68, -1), np.full(68, -1), "/S")
    assert split_result(res, lone) == [res]


def test_merge_errors(parts):
    with pytest.raises(JobError, match="/C"):
        merge_parts([], "/C", np.eye(4))
    clash = FaceInput("/C/x", parts[1].points, parts[1].face_vertex_counts,
                      parts[1].face_vertex_indices, landmarks=np.where(np.arange(68) == 2, 0, -1))
    with pytest.raises(JobError, match="landmark 2 is authored on both /C/skin and /C/x"):
        merge_parts([parts[0], clash], "/C", np.eye(4))
    late = FaceInput("/C/y", parts[1].points, parts[1].face_vertex_counts,
                     parts[1].face_vertex_indices,
                     time_samples=(np.array([1.0, 3.0]), np.stack([parts[1].points] * 2)))
    with pytest.raises(JobError, match="different time samples"):
        merge_parts([parts[0], late], "/C", np.eye(4))


def test_merge_seed_primvars_into_root_numbering(parts):
    from dataclasses import replace

    skin = replace(parts[0], seeds=np.array([1, 2, -1, -1, -1]))
    eye = replace(parts[1], seeds=np.array([-1, -1, 3, -1, -1]))
    m = merge_parts([skin, eye, parts[2]], "/C", np.eye(4))
    assert m.seeds.tolist() == [1, 2, 8 + 3, -1, -1]
    assert merge_parts(parts, "/C", np.eye(4)).seeds is None
    with pytest.raises(JobError, match="seed 0 is authored on both /C/skin and /C/eyeL"):
        merge_parts([skin, replace(eye, seeds=np.array([4, -1, -1, -1, -1]))], "/C", np.eye(4))
