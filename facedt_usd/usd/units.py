"""The units a face was modelled in, when it comes from a layer of other units (pxr).

USD reads ``metersPerUnit`` from the stage's root layer only: a head referenced from an asset
in decimetres (``metersPerUnit = 0.1``) into a shot in centimetres (``0.01``) keeps its numbers,
so in the shot it is ten times smaller than its asset says, unless the shot authors the
corrective scale on the referencing prim (``UsdGeom`` leaves that to the pipeline). The
transfer does not care (it works in each face's own canonical frame), but every figure in
millimetres does: the report's self-checks, the review's colour bars, the lid and lip
thresholds.

:func:`face_units` finds, for a face's mesh, the layer stack that gives its points their value
(``Usd.Attribute.GetResolveInfo``), that layer stack's authored ``metersPerUnit``, and the scale
the shot puts on the asset (the mesh's world scale in the shot over its world scale in the
asset opened alone). When the asset's units differ and that scale does not make up for them,
the face's millimetres are taken in the asset's units and the ``layer-units`` rule warns.

Some DCCs author units that do not match their numbers (Blender's exporter writes
``metersPerUnit = 1`` over centimetre values), so the asset's units are believed only where
they make the face a face: its largest extent within :data:`FACE_EXTENT_M` metres. Where only
the shot's units do, those are kept and the rule notes the asset's claim; where neither does,
the shot's are kept.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np
from pxr import Usd, UsdGeom

from facedt_usd.usd.placement import Placement
from facedt_usd.usd.values import points_at_default

__all__ = ["FaceUnits", "face_units", "authored_meters_per_unit"]

#: relative difference under which two scales (or two unit sizes) count as equal
_SAME = 1e-3
#: (min, max) largest extent in metres of anything that can be a face (a definition of what a
#: head's size can be, from a mouse's to a giant's; not a tuning knob)
FACE_EXTENT_M = (0.04, 4.0)
#: the units a face's numbers are commonly in (metres, decimetres, centimetres, millimetres,
#: inches), and a head's usual largest extent (m): which of them to name for a face of no size
_COMMON_UNITS = (1.0, 0.1, 0.01, 0.001, 0.0254)
_HEAD_M = 0.25
#: (min, max) largest extent in metres beyond which a face in the stage's own units is no face
#: by a wide margin (a human head written in metres into a centimetre stage is 2.5 mm across,
#: in centimetres into a metre stage 25 m); wider than :data:`FACE_EXTENT_M`, since the stage's
#: units are the ones USD defines and a small creature or a test blob may be a few cm
_NO_FACE_M = (0.01, 10.0)


@dataclass(frozen=True)
class FaceUnits:
    """Units of one face.

    meters_per_unit : metres per world unit of the shot *for this face* (the stage's unless the
    face comes uncorrected from a layer of other units); stage_mpu : the stage's; layer : the
    asset layer of other units (None when the face is in the stage's units or corrected);
    layer_mpu : its metersPerUnit; wanted_scale : the scale the shot should put on the asset
    (layer_mpu / stage_mpu); found_scale : the scale it puts.
    """

    meters_per_unit: float
    stage_mpu: float
    layer: str | None = None
    layer_mpu: float | None = None
    wanted_scale: float = 1.0
    found_scale: float = 1.0
    believed: bool = True
    extent_m: float | None = None  # (set for a face in the stage's units) largest extent, m


    @property
    def mismatch(self) -> bool:
        return self.layer is not None

    @property
    def unlikely(self) -> bool:
        """A face in the stage's units whose size in them is no face's (a 3 mm head)."""
        return self.extent_m is not None and not (
            _NO_FACE_M[0] <= self.extent_m <= _NO_FACE_M[1])

    def size_message(self, authored: bool) -> str:
        """What is wrong and what to do (for an :attr:`unlikely` face); ``authored``: whether
        the stage authors its metersPerUnit (else USD's fallback, centimetres)."""
        extent_units = self.extent_m / self.meters_per_unit
        fits = min(_COMMON_UNITS, key=lambda m: abs(np.log(extent_units * m / _HEAD_M)))
        whose = "the stage's" if authored else "USD's fallback: the stage authors none"
        return (f"the face is {1000.0 * self.extent_m:.3g} mm across in the stage's units "
                f"(metersPerUnit {self.meters_per_unit:g}, {whose}): no face is that size. If "
                f"its numbers are in other units (metersPerUnit {fits:g} makes it "
                f"{extent_units * fits * 1000.0:.3g} mm), author that metersPerUnit on the layer "
                "it comes from, or scale it in the shot. The transfer is unaffected; its "
                "millimetres (report, review, lid and lip checks) are taken as they stand")

    def message(self) -> str:
        """What is wrong and what to do (for a mismatched face)."""
        name = os.path.basename(self.layer or "")
        if not self.believed:
            return (f"its points come from {name}, which authors metersPerUnit "
                    f"{self.layer_mpu:g} (the stage: {self.stage_mpu:g}), but in those units "
                    "the face would not be face-sized: its numbers are taken in the stage's "
                    "units (a DCC that writes units unlike its values); set the asset's "
                    "metersPerUnit to match its values")
        return (f"its points come from {name} (metersPerUnit {self.layer_mpu:g}) into a stage of "
                f"metersPerUnit {self.stage_mpu:g}, scaled x{self.found_scale:.4g} where the "
                f"units want x{self.wanted_scale:.4g}: USD does not rescale references, so the "
                "face's size in this shot is not its asset's. The transfer is unaffected; its "
                "millimetres (report, review, lid and lip checks) are taken in the asset's units. "
                f"To fix the shot, scale the referencing prim by {self.wanted_scale:.4g} or give "
                "the shot the asset's metersPerUnit")


def authored_meters_per_unit(layer) -> float | None:
    """The ``metersPerUnit`` a layer authors, or None when it authors none."""
    root = layer.pseudoRoot
    if root.HasInfo(UsdGeom.Tokens.metersPerUnit):
        try:
            return float(root.GetInfo(UsdGeom.Tokens.metersPerUnit))
        except (TypeError, ValueError):
            return None
    return None


def _scale(m) -> float:
    a = np.array(m, dtype=np.float64).reshape(4, 4)[:3, :3]
    return float(np.cbrt(abs(np.linalg.det(a))))


def _extent(points, to_world) -> float:
    """Largest extent of points (n, 3) under a (4, 4) row-vector transform, world units."""
    if points is None or len(points) == 0:
        return 0.0
    m = np.array(to_world, dtype=np.float64).reshape(4, 4)
    w = np.asarray(points, dtype=np.float64) @ m[:3, :3]
    return float(np.ptp(w, axis=0).max())


def _is_face_sized(extent_m: float) -> bool:
    return FACE_EXTENT_M[0] <= extent_m <= FACE_EXTENT_M[1]


def face_units(stage: Usd.Stage, meshes, placement: Placement | None = None) -> FaceUnits:
    """Units of the face made of the Mesh prims ``meshes`` (see the module docstring): those
    of the layer stack that gives the largest mesh its points; a face in the stage's units
    carries its largest extent in metres (``extent_m``).

    placement : the shot's :class:`~facedt_usd.usd.placement.Placement` (made when None): the
    meshes' transforms as drawn at rest (a skinned mesh's ``geomBindTransform`` and skeleton).
    """
    placement = placement or Placement(stage)
    units, mesh_prim, points = _face_units(stage, meshes, placement)
    if units.mismatch or mesh_prim is None or points is None:
        return units
    points = points[np.isfinite(points).all(axis=1)]  # (the mesh rules judge the others)
    to_world = placement.local_to_world(mesh_prim)
    if len(points) < 2 or not np.isfinite(to_world).all():
        return units
    extent = _extent(points, to_world) * units.meters_per_unit
    return replace(units, extent_m=extent) if extent > 0 else units  # (0: the mesh rules')


def _face_units(stage, meshes, placement):
    """(FaceUnits, the largest mesh or None, its points or None) of :func:`face_units`."""
    stage_mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    plain = FaceUnits(stage_mpu, stage_mpu)
    if not meshes:
        return plain, None, None
    sized = []
    for m in meshes:
        pts = points_at_default(UsdGeom.Mesh(m).GetPointsAttr())
        sized.append((0 if pts is None else len(pts), m, pts))
    _, mesh_prim, points = max(sized, key=lambda x: x[0])
    attr = UsdGeom.Mesh(mesh_prim).GetPointsAttr()
    info = attr.GetResolveInfo(Usd.TimeCode.Default()) if attr else None
    node = info.GetNode() if info is not None else None
    if node is None or not node or node.IsRootNode():
        return plain, mesh_prim, points
    root_layer = node.layerStack.identifier.rootLayer
    layer_mpu = authored_meters_per_unit(root_layer) if root_layer else None
    if layer_mpu is None or layer_mpu <= 0 or abs(layer_mpu / stage_mpu - 1.0) <= _SAME:
        return plain, mesh_prim, points
    to_world = placement.local_to_world(mesh_prim)
    in_shot = _scale(to_world)
    asset = Usd.Stage.Open(root_layer, Usd.Stage.LoadNone)
    prim = asset.GetPrimAtPath(node.path) if asset else None
    in_asset = _scale(Placement(asset).local_to_world(prim)) if prim else 1.0
    found = in_shot / max(in_asset, 1e-300)
    wanted = layer_mpu / stage_mpu
    if abs(found / wanted - 1.0) <= _SAME:
        return plain, mesh_prim, points
    extent = _extent(points, to_world)  # shot world units
    mpu = layer_mpu / max(found, 1e-300)
    # where neither makes it a face the stage's are kept (the review compares the faces' sizes)
    believed = _is_face_sized(extent * mpu)
    return FaceUnits(mpu if believed else stage_mpu, stage_mpu,
                     root_layer.realPath or root_layer.identifier, layer_mpu, wanted, found,
                     believed), mesh_prim, points
