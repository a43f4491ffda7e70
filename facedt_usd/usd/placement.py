"""Where a mesh's points stand in the shot, as a viewer draws the face at rest (pxr).

For a plain mesh that is its local-to-world transform (``UsdGeom.XformCache`` at the default
time). A mesh skinned to joints is drawn by UsdSkel, which ignores the prim's own transform:
the points are taken into the skeleton's space by the binding's ``geomBindTransform`` (G, the
identity when none is authored; inherited from an ancestor's binding), skinned there, and drawn
through the Skeleton prim's local-to-world (S). At the bind pose the skinning is the identity,
so the face's rest is ``points · G · S`` (row vectors). Exporters usually write G equal to the
mesh's world transform at bind, and then both agree; some write the prim at the identity and
the units or up axis into G (points in millimetres with G = 0.1, a Z-up mesh turned by G), and
reading the prim's transform alone would take the face at another size and orientation than
every viewer shows.

The bind pose is the rest on purpose: blend shapes apply to the points before skinning, the
rig's animation (or a rest pose that is not its bind pose) is the rig's own, and the output
checks leave the joint influences out (:mod:`facedt_usd.usd.check`).

Transforms written as time samples alone (an animated character's root, a DCC that writes
every channel at frame 1): USD gives such an op no value at the default time, so the default
time's transform leaves it out (the identity in its place: a head keyed at scale 0.01 would be
read a hundred times larger). As for points (:func:`facedt_usd.usd.values.points_at_default`),
an op without a default value is read at its first time sample; a chain whose ops all have
defaults is read by ``UsdGeom.XformCache`` as before, to the bit.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel

__all__ = ["Placement"]

_PRED = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)


class Placement:
    """Local-to-world transforms of a stage's prims at the default time, skinned meshes at
    their bind pose (see the module docstring). One per stage; caches as it goes.
    """

    def __init__(self, stage: Usd.Stage):
        self.stage = stage
        self.xforms = UsdGeom.XformCache(Usd.TimeCode.Default())
        self._skel = UsdSkel.Cache()
        self._populated = set()

    def skinning(self, prim):
        """The UsdSkel skinning query with joint influences that draws Mesh ``prim``, or None."""
        if not prim or not prim.IsA(UsdGeom.PointBased):
            return None
        root = UsdSkel.Root.Find(prim)
        if not root:
            return None
        if root.GetPath() not in self._populated:  # one traversal per SkelRoot
            self._skel.Populate(root, _PRED)
            self._populated.add(root.GetPath())
        query = self._skel.GetSkinningQuery(prim)
        return query if query and query.HasJointInfluences() else None

    def _bound(self, prim):
        """(skinning query, Skeleton) of a mesh UsdSkel skins to a skeleton, else None."""
        query = self.skinning(prim)
        skel = UsdSkel.BindingAPI(prim).GetInheritedSkeleton() if query else None
        return (query, skel) if skel else None

    def placed_by(self, prim) -> str:
        """``"geomBindTransform"`` for a mesh UsdSkel skins, else ``"xformOps"``
        (``FaceInput.placed_by``)."""
        return "geomBindTransform" if self._bound(prim) else "xformOps"

    def local_to_world(self, prim) -> np.ndarray:
        """(4, 4) float64 row-vector transform taking ``prim``'s local points to the world as
        drawn at rest: ``G · S`` for a mesh skinned to a skeleton, the prim's transform
        otherwise."""
        bound = self._bound(prim)
        if bound is None:
            return self._plain(prim)
        query, skel = bound
        g = np.array(query.GetGeomBindTransform(Usd.TimeCode.Default()), np.float64)
        return g.reshape(4, 4) @ self._plain(skel.GetPrim())

    def _plain(self, prim) -> np.ndarray:
        """(4, 4) local-to-world of ``prim`` at the default time, an op without a default value
        at its first time sample."""
        if not any(_sampled_only(p) for p in _chain(prim)):
            return np.array(self.xforms.GetLocalToWorldTransform(prim),
                            dtype=np.float64).reshape(4, 4)
        m = np.eye(4)
        for p in _chain(prim):  # from the prim up: each ancestor's transform after it
            m = m @ _local(p)
        return m


def _chain(prim) -> list:
    """``prim`` and the ancestors whose transforms apply to it (up to the root, or to the first
    prim that resets the transform stack, that one included), nearest first."""
    out = []
    p = prim
    while p and not p.IsPseudoRoot():
        out.append(p)
        if p.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(p).GetResetXformStack():
            break
        p = p.GetParent()
    return out


def _ops(prim) -> list:
    return UsdGeom.Xformable(prim).GetOrderedXformOps() if prim.IsA(UsdGeom.Xformable) else []


def _sampled_only(prim) -> bool:
    """Whether an op of ``prim`` has time samples and no default value."""
    return any(op.GetAttr().GetNumTimeSamples() and
               op.GetAttr().Get(Usd.TimeCode.Default()) is None for op in _ops(prim))


def _local(prim) -> np.ndarray:
    """(4, 4) row-vector local transform of ``prim``: its ops in order, each at the default
    time, or at its first time sample when it has no default value."""
    m = np.eye(4)
    for op in _ops(prim):
        attr = op.GetAttr()
        time = Usd.TimeCode.Default()
        if attr.Get(time) is None and attr.GetNumTimeSamples():
            time = Usd.TimeCode(attr.GetTimeSamples()[0])
        m = np.array(op.GetOpTransform(time), dtype=np.float64).reshape(4, 4) @ m
    return m
