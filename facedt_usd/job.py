"""Plain-data description of a job and its results, shared by the USD layer and the core.

No pxr types here: ``facedt_usd.usd.read`` fills these from a stage and ``facedt_usd.usd.author``
writes :class:`TargetResult` back. All point data is in the mesh's *local* point space (the space
of its ``points`` attribute and of blend-shape offsets).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Inbetween", "BlendShapeData", "FaceInput", "Job", "ShapeResult", "TargetResult"]


class SubsetName(str):
    """A part name taken from a face GeomSubset (``FaceInput.subsets``), not from a prim: it
    tells what grows on the skin (lashes, brows), but two faces sharing one do not pair their
    pieces by it (material names are often a DCC's defaults: ``Material.001``)."""


@dataclass(frozen=True, eq=False)
class Inbetween:
    """One inbetween of a blend shape.

    weight : float (any value except 0 and 1; Pixar allows < 0 and > 1)
    offsets : (n, 3) float64, dense over all points of the mesh
    normal_offsets : (n, 3) float64 or None
    """

    name: str
    weight: float
    offsets: np.ndarray
    normal_offsets: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class BlendShapeData:
    """A blend shape made dense.

    name : str
        The name the shape is bound under (``skel:blendShapes`` entry).
    prim_path : str
        The BlendShape prim (or expression mesh) it came from.
    offsets : (n, 3) float64
        Dense offsets over all points (sparse ``pointIndices`` expanded, zeros elsewhere).
    point_indices : (k,) int64 or None
        The original sparse indices, None when the shape was dense.
    normal_offsets : (n, 3) float64 or None
    inbetweens : tuple[Inbetween, ...]
    """

    name: str
    prim_path: str
    offsets: np.ndarray
    point_indices: np.ndarray | None = None
    normal_offsets: np.ndarray | None = None
    inbetweens: tuple = ()


@dataclass(frozen=True, eq=False)
class FaceInput:
    """A face mesh read from the stage.

    prim_path : str
    points : (n, 3) float64, local space at the stage's default time
    face_vertex_counts : (f,) int64
    face_vertex_indices : (sum,) int64
    local_to_world : (4, 4) float64, row-vector convention
    blend_shapes : tuple[BlendShapeData, ...]
    landmarks : (68,) int64 or None
        Vertex ids authored on the mesh as ``primvars:facedt:landmarks`` (-1 = unused): used
        instead of detection.
    seeds : (5,) int64 or None
        Seed vertex ids authored as ``primvars:facedt:seeds`` in
        :data:`~facedt_usd.landmarks.seeds.SEED_NAMES` order (eye_right, eye_left, nose_tip,
        mouth_right, mouth_left; -1 = not given): they start the detector (landmark ids win).
    time_samples : (times (k,) float64, points (k, n, 3) float64) or None
        Animated points (a point cache).
    parts : tuple of (prim_path str, start int, count int, part_to_root (4, 4) float64)
        Set when the face is several Mesh prims under ``prim_path`` (see
        :mod:`facedt_usd.parts`): vertices ``start:start+count`` are that part's, in this
        (the root's) space; ``part_to_root`` maps its local points here (row vectors).
    existing_shapes : tuple of (mesh prim path str, names tuple of str)
        Per Mesh prim of the face that already has blend shapes: the names its binding lists
        and the channels its skeleton's animation drives (``output.existing_shapes``).
    subsets : (n,) object or None
        Per vertex, the name of the face ``GeomSubset`` its polygons belong to (the
        ``materialBind`` family when the mesh has one; None where none), for meshes split by
        two or more: a one-mesh export keeps its parts' names there (``Eyelashes``, ``Brows``).
    placed_by : str
        What ``local_to_world`` comes from: ``"xformOps"`` (the prim's and its ancestors'
        transforms) or ``"geomBindTransform"`` (a mesh UsdSkel skins: its bind transform and
        its skeleton's transform), for the messages that ask to fix it.
    """

    prim_path: str
    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    local_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    blend_shapes: tuple = ()
    landmarks: np.ndarray | None = None
    time_samples: tuple | None = None
    parts: tuple = ()
    seeds: np.ndarray | None = None
    meters_per_unit: float | None = None
    existing_shapes: tuple = ()
    subsets: np.ndarray | None = None
    placed_by: str = "xformOps"

    @property
    def name(self) -> str:
        return self.prim_path.rsplit("/", 1)[-1] or self.prim_path


@dataclass(frozen=True, eq=False)
class Job:
    """What to do: one source with shapes, one or more targets.

    stage_path : str
        The input file (root layer).
    up_axis : "Y" or "Z"
    meters_per_unit : float
    front : str or (3,) or None
        World direction the faces look towards (None: the stage's default).
    options : dict
        Options authored on the job prim (overridden by command-line flags in the api).
    job_prim : str or None
    """

    stage_path: str
    source: FaceInput
    targets: tuple
    up_axis: str = "Y"
    meters_per_unit: float = 0.01
    front: object = None
    options: dict = field(default_factory=dict)
    job_prim: str | None = None
    time_codes: tuple | None = None  # (start, end, fps) of the stage when it has them


@dataclass(frozen=True, eq=False)
class ShapeResult:
    """A transferred shape, offsets in the *target's* local space.

    offsets : (n_target, 3) float64 dense
    inbetweens : tuple[Inbetween, ...] with target-space offsets
    normal_offsets : (n_target, 3) float64 or None
    """

    name: str
    offsets: np.ndarray
    inbetweens: tuple = ()
    normal_offsets: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class TargetResult:
    """Everything authored on one target.

    prim_path : str
    shapes : tuple[ShapeResult, ...]
    landmarks : (68,) int64, target vertex ids in iBUG order, -1 for unused
    source_landmarks : (68,) int64, source vertex ids, -1 for unused
    source_prim : str
    closest_source_vertex : (n_target,) int64 or None
        Per target vertex, the nearest vertex of the deformed source (correspondence primvar).
    correspondence_distance : (n_target,) float32 or None
        Distance to it, in target local units.
    """

    prim_path: str
    shapes: tuple
    landmarks: np.ndarray
    source_landmarks: np.ndarray
    source_prim: str
    closest_source_vertex: np.ndarray | None = None
    correspondence_distance: np.ndarray | None = None
    time_samples: tuple | None = None  # (times (k,), points (k, n, 3)) for point caches
