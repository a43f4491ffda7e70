"""Faces made of several prims: merge the part meshes into one face, split results back.

A character's face may be several Mesh prims under one prim (skin, eyeL, eyeR, teeth, tongue).
The USD layer reads every part as a :class:`~facedt_usd.job.FaceInput` in its own local space;
:func:`merge_parts` concatenates them into ONE FaceInput in the *root prim's* space, so the core
sees one face with several disconnected pieces (see :mod:`facedt_usd.transfer.pieces`: the skin
gets the deformation transfer, the other pieces follow rigidly). :func:`split_result` maps a
:class:`~facedt_usd.job.TargetResult` of the merged face back to one result per part mesh, in
that part's local space, ready to author.

Conventions
-----------
Row vectors, as everywhere in facedt-usd: ``p_root = [p_local, 1] @ part_to_root`` with
``part_to_root = part_local_to_world @ inv(root_to_world)``. Offsets are vectors: they use the
linear part only. Normal offsets (differences of unit normals) are mapped exactly: rest and
deformed normals both go through the normal matrix ``sign(det L) inv(L).T`` (the direction
of the cofactor matrix, so a mirrored part keeps the normals its triangles give) and are
renormalised.

Merging rules
-------------
* blend shapes by name, in order of first appearance (part order, then binding order); a part
  without a shape contributes zero offsets; inbetweens by (name, weight); normal offsets are
  kept when any part has them (zeros elsewhere); ``point_indices`` is the union of the parts'
  sparse indices when no part holds the shape dense;
* landmarks and seeds: each part's authored ids are offset into the merged numbering; two parts
  giving an id for the same landmark is an error;
* time samples: merged when every animated part has the same times (static parts are held at
  their rest points); different times are an error.

No pxr here.
"""

from __future__ import annotations

import logging

import numpy as np

from facedt_usd.errors import JobError
from facedt_usd.job import BlendShapeData, FaceInput, Inbetween, ShapeResult, TargetResult
from facedt_usd.mesh import triangulate, vertex_normals

__all__ = ["merge_parts", "split_result", "split_ids", "transform_points"]

log = logging.getLogger(__name__)


def transform_points(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``[p, 1] @ m`` for row-vector points.

    points : (..., 3) float64 ; m : (4, 4) float64 -> (..., 3) float64
    """
    p = np.asarray(points, dtype=np.float64)
    return p @ m[:3, :3] + m[3, :3]


def _normal_map(rest_normals: np.ndarray, dn: np.ndarray, lin: np.ndarray) -> np.ndarray:
    """Normal offsets ``dn`` (n, 3) at unit ``rest_normals`` (n, 3) mapped through the linear
    map ``lin`` (3, 3): normalize((n + dn) N) - normalize(n N), N = inv(lin).T (row vectors)."""
    nmat = np.linalg.inv(lin).T * np.sign(np.linalg.det(lin))  # cofactor direction

    def unit(v):
        ln = np.linalg.norm(v, axis=1, keepdims=True)
        return v / np.where(ln > 0, ln, 1.0)

    return unit((rest_normals + dn) @ nmat) - unit(rest_normals @ nmat)


def _tris(face: FaceInput) -> np.ndarray:
    return triangulate(face.face_vertex_counts, face.face_vertex_indices, len(face.points),
                       name=face.prim_path)[0]


def merge_parts(parts: list[FaceInput], root_path: str, root_to_world: np.ndarray) -> FaceInput:
    """Concatenate part meshes into one FaceInput in the root prim's space.

    Parameters
    ----------
    parts : list of FaceInput, each in its own local space (``local_to_world`` (4, 4) set)
    root_path : str
        The prim that holds the parts; the merged face is named after it.
    root_to_world : (4, 4) float64, row-vector convention

    Returns
    -------
    FaceInput with ``prim_path=root_path``, ``local_to_world=root_to_world`` and ``parts`` =
    ((part prim path, first vertex, vertex count, part_to_root (4, 4)), ...).

    Raises
    ------
    JobError
        No parts; two parts authoring the same landmark; point caches with different times.
    """
    if not parts:
        raise JobError("holds no Mesh to read as a face", prim=root_path)
    r2w = np.asarray(root_to_world, dtype=np.float64).reshape(4, 4)
    w2r = np.linalg.inv(r2w)
    points, counts, indices, records = [], [], [], []
    start = 0
    for p in parts:
        m = np.asarray(p.local_to_world, dtype=np.float64) @ w2r
        n = len(p.points)
        points.append(transform_points(p.points, m))
        counts.append(np.asarray(p.face_vertex_counts, dtype=np.int64))
        indices.append(np.asarray(p.face_vertex_indices, dtype=np.int64) + start)
        records.append((p.prim_path, start, n, m))
        start += n
    shapes = _merge_shapes(parts, records, start)
    landmarks = _merge_landmarks(parts, records, root_path)
    seeds = _merge_landmarks(parts, records, root_path, "seeds")
    time_samples = _merge_caches(parts, records, root_path)
    log.debug("merged %d parts under %s: %d points, %d shapes", len(parts), root_path,
              start, len(shapes))
    subsets = None
    if any(p.subsets is not None for p in parts):
        subsets = np.concatenate([p.subsets if p.subsets is not None else
                                  np.full(len(p.points), None, dtype=object) for p in parts])
    return FaceInput(prim_path=root_path, points=np.concatenate(points),
                     face_vertex_counts=np.concatenate(counts),
                     face_vertex_indices=np.concatenate(indices), local_to_world=r2w,
                     blend_shapes=shapes, landmarks=landmarks, seeds=seeds,
                     time_samples=time_samples, parts=tuple(records),
                     existing_shapes=tuple(e for p in parts for e in p.existing_shapes),
                     subsets=subsets)


class _PartNormals:
    """Normal offsets of part ``i`` mapped into the root space (rest normals cached)."""

    def __init__(self, parts: list[FaceInput], records: list):
        self.parts, self.records, self.rest = parts, records, {}

    def __call__(self, i: int, dn) -> np.ndarray:
        if i not in self.rest:
            self.rest[i] = vertex_normals(self.parts[i].points, _tris(self.parts[i]))
        lin = np.asarray(self.records[i][3], np.float64)[:3, :3]
        return _normal_map(self.rest[i], np.asarray(dn, np.float64), lin)


def _merge_shapes(parts: list[FaceInput], records: list, n_total: int) -> tuple:
    """Blend shapes of every part merged by name over the ``n_total`` root points."""
    names: list[str] = []
    for p in parts:
        for bs in p.blend_shapes:
            if bs.name not in names:
                names.append(bs.name)
    normals = _PartNormals(parts, records)
    return tuple(_merge_shape(name, parts, records, n_total, normals) for name in names)


def _merge_shape(name: str, parts: list[FaceInput], records: list, n_total: int,
                 normals: _PartNormals) -> BlendShapeData:
    """One blend shape ``name`` over all parts (zero on the parts that lack it)."""
    offs = np.zeros((n_total, 3))
    nrm = None
    sparse_idx: list | None = []
    ib_keys: list = []
    ib_offs: dict = {}
    ib_nrm: dict = {}
    prim_paths = []
    for i, (p, (_, s0, n, m)) in enumerate(zip(parts, records)):
        bs = next((b for b in p.blend_shapes if b.name == name), None)
        if bs is None:
            continue
        prim_paths.append(bs.prim_path)
        offs[s0:s0 + n] = np.asarray(bs.offsets, np.float64) @ m[:3, :3]
        if bs.point_indices is None:
            sparse_idx = None
        elif sparse_idx is not None:
            sparse_idx.append(np.asarray(bs.point_indices, np.int64) + s0)
        if bs.normal_offsets is not None:
            nrm = np.zeros((n_total, 3)) if nrm is None else nrm
            nrm[s0:s0 + n] = normals(i, bs.normal_offsets)
        for ib in bs.inbetweens:
            key = (ib.name, float(ib.weight))
            if key not in ib_offs:
                ib_keys.append(key)
                ib_offs[key] = np.zeros((n_total, 3))
            ib_offs[key][s0:s0 + n] = np.asarray(ib.offsets, np.float64) @ m[:3, :3]
            if ib.normal_offsets is not None:
                ib_nrm.setdefault(key, np.zeros((n_total, 3)))
                ib_nrm[key][s0:s0 + n] = normals(i, ib.normal_offsets)
    idx = None
    if sparse_idx is not None:
        idx = np.unique(np.concatenate(sparse_idx)) if sparse_idx else np.zeros(0, np.int64)
    inbs = tuple(Inbetween(k[0], k[1], ib_offs[k], ib_nrm.get(k)) for k in ib_keys)
    return BlendShapeData(name=name, prim_path=prim_paths[0], offsets=offs,
                          point_indices=idx, normal_offsets=nrm, inbetweens=inbs)


def _merge_landmarks(parts: list[FaceInput], records: list, root_path: str,
                     attr: str = "landmarks"):
    """(68,) int64 landmark ids (``attr="seeds"``: (5,) seed ids) in root vertex numbering,
    or None when no part has any."""
    landmarks = None
    owner: dict = {}
    what = "landmark" if attr == "landmarks" else "seed"
    for p, (path, s0, n, _) in zip(parts, records):
        if getattr(p, attr) is None:
            continue
        lm = np.asarray(getattr(p, attr), dtype=np.int64)
        if landmarks is None:
            landmarks = np.full(lm.shape, -1, dtype=np.int64)
        for k in np.flatnonzero(lm >= 0):
            if landmarks[k] >= 0:
                raise JobError(f"{what} {k} is authored on both {owner[k]} and {path}: "
                               f"keep primvars:facedt:{attr} on one part (the skin) or set "
                               "the other's entry to -1", prim=root_path)
            landmarks[k] = lm[k] + s0
            owner[k] = path
    return landmarks


def _merge_caches(parts: list[FaceInput], records: list, root_path: str):
    """(times (k,), points (k, n_total, 3)) of the parts' point caches in root space, parts
    without one held at rest; None when no part is animated."""
    animated = [p for p in parts if p.time_samples is not None]
    if not animated:
        return None
    times = np.asarray(animated[0].time_samples[0], dtype=np.float64)
    for p in animated[1:]:
        t = np.asarray(p.time_samples[0], dtype=np.float64)
        if t.shape != times.shape or not np.array_equal(t, times):
            raise JobError(f"the point caches of {animated[0].prim_path} and {p.prim_path} "
                           "have different time samples: bake every part of the face at "
                           "the same frames", prim=root_path)
    frames = []
    for p, (_, _, n, m) in zip(parts, records):
        pts = (np.asarray(p.time_samples[1], np.float64) if p.time_samples is not None
               else np.broadcast_to(np.asarray(p.points, np.float64), (len(times), n, 3)))
        frames.append(transform_points(pts, m))
    return times, np.concatenate(frames, axis=1)


def split_ids(ids: np.ndarray, merged: FaceInput) -> dict:
    """Merged vertex ids (e.g. 68 landmarks, -1 unused) as ids of each part.

    Returns
    -------
    {part prim path: (len(ids),) int64}: the part's local id where the merged id falls in the
    part, -1 elsewhere.
    """
    ids = np.asarray(ids, dtype=np.int64)
    out = {}
    for path, s0, n, _ in merged.parts:
        inside = (ids >= s0) & (ids < s0 + n)
        out[path] = np.where(inside, ids - s0, -1)
    return out


def split_result(result: TargetResult, merged: FaceInput) -> list[TargetResult]:
    """One TargetResult per part of ``merged``, in each part's local space.

    Offsets go through the linear part of ``inv(part_to_root)``, normal offsets through its
    normal matrix (renormalised), time-sampled points through the full affine map. A shape
    that is exactly zero on a part (offsets, inbetweens and normal offsets) is left out of that
    part's result. Landmarks outside a part become -1; the correspondence primvars are sliced
    per part (their values stay vertex ids of the source face, ``result.source_prim``).

    Parameters
    ----------
    result : TargetResult of the merged face (arrays over all merged points)
    merged : FaceInput with ``parts``

    Returns
    -------
    list of TargetResult, in part order.
    """
    if not merged.parts:
        return [result]
    lm = split_ids(result.landmarks, merged)
    out = []
    for path, s0, n, m in merged.parts:
        sl = slice(s0, s0 + n)
        inv = np.linalg.inv(np.asarray(m, np.float64))
        lin = inv[:3, :3]
        rest = merged.points[sl]
        base = None

        def nmap(dn):
            nonlocal base
            if base is None:
                counts = np.asarray(merged.face_vertex_counts, np.int64)
                fvi = np.asarray(merged.face_vertex_indices, np.int64)
                first = fvi[np.concatenate([[0], np.cumsum(counts)[:-1]])]
                face_in = (first >= s0) & (first < s0 + n)
                tris = triangulate(counts[face_in], fvi[np.repeat(face_in, counts)] - s0, n,
                                   name=path)[0]
                base = vertex_normals(rest, tris)
            return _normal_map(base, np.asarray(dn, np.float64)[sl], lin)

        shapes = []
        for s in result.shapes:
            off = np.asarray(s.offsets, np.float64)[sl] @ lin
            ibs = tuple(Inbetween(ib.name, ib.weight,
                                  np.asarray(ib.offsets, np.float64)[sl] @ lin,
                                  None if ib.normal_offsets is None else nmap(ib.normal_offsets))
                        for ib in s.inbetweens)
            nrm = None if s.normal_offsets is None else nmap(s.normal_offsets)
            arrays = [off] + [ib.offsets for ib in ibs]
            arrays += [a for a in [nrm] + [ib.normal_offsets for ib in ibs] if a is not None]
            if not any(np.any(a != 0) for a in arrays):
                continue
            shapes.append(ShapeResult(s.name, off, ibs, nrm))
        ts = None
        if result.time_samples is not None:
            times, pts = result.time_samples
            ts = (np.asarray(times, np.float64),
                  transform_points(np.asarray(pts, np.float64)[:, sl], inv))
        cs = result.closest_source_vertex
        cd = result.correspondence_distance
        unit = float(np.cbrt(abs(np.linalg.det(lin))))  # root units -> part units
        out.append(TargetResult(
            prim_path=path, shapes=tuple(shapes), landmarks=lm[path],
            source_landmarks=result.source_landmarks, source_prim=result.source_prim,
            closest_source_vertex=None if cs is None else np.asarray(cs)[sl],
            correspondence_distance=(None if cd is None else
                                     (np.asarray(cd)[sl] * unit).astype(np.float32)),
            time_samples=ts))
    return out
