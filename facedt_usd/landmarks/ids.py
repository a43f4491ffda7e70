"""Validated landmark vertex ids: the one check of the 68 iBUG ids a face's landmarks are given as.

Ids come from four places: the ``primvars:facedt:landmarks`` primvar on a mesh, a landmarks JSON
file (``--landmarks-json``), plain data given to :func:`facedt_usd.api.process`, and the landmark
stage itself. Each goes through :meth:`LandmarkIds.parse` and every problem raises one error
class, :class:`~facedt_usd.errors.LandmarkIdsError`, whose message names the prim, where the ids
came from and what to do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facedt_usd.errors import LandmarkIdsError
from facedt_usd.landmarks.ibug import N_LANDMARKS

__all__ = ["N_LANDMARKS", "LandmarkIds"]

_REMEDY = ("give 68 integer vertex ids of this mesh in iBUG order, -1 for a landmark that is not "
           "used")


@dataclass(frozen=True)
class LandmarkIds:
    """68 vertex ids of one mesh in iBUG order; -1 marks a landmark that is not used.

    ids : (68,) int64, read-only, each in [-1, n_points - 1].
    origin : where the ids came from (``"primvar"``, ``"landmarks JSON"``, ``"overrides"``,
        ``"detected"``), for messages and the report.
    """

    ids: np.ndarray
    origin: str

    @classmethod
    def parse(cls, values, n_points: int, prim: str | None, origin: str) -> "LandmarkIds":
        """Check ``values`` and return them as LandmarkIds.

        values : any sequence or array of 68 numbers. Integral floats (``3.0``) are accepted,
            fractional ones (``0.7``), booleans, strings, NaN and Inf are not.
        n_points : number of points of the mesh the ids index.

        Raises LandmarkIdsError naming ``prim`` and ``origin``.
        """

        def fail(what: str) -> None:
            raise LandmarkIdsError(f"{origin}: {what}; {_REMEDY}", prim=prim)

        if isinstance(values, (str, bytes)) or values is None:
            fail(f"expected a list of {N_LANDMARKS} vertex ids, got {type(values).__name__}")
        try:
            arr = np.asarray(values)
        except (TypeError, ValueError) as exc:  # ragged nesting
            fail(f"not a flat list of numbers ({exc})")
        if arr.dtype == object or arr.dtype.kind in "USb":
            got = "mixed values" if arr.dtype == object else arr.dtype.name
            fail(f"expected integers, got {got}")
        if arr.ndim != 1 or arr.shape[0] != N_LANDMARKS:
            fail(f"expected {N_LANDMARKS} ids, got shape {tuple(arr.shape)}")
        if arr.dtype.kind == "f":
            if not np.isfinite(arr).all():
                fail(f"non-finite value at landmark {int(np.flatnonzero(~np.isfinite(arr))[0])}")
            frac = arr != np.round(arr)
            if frac.any():
                k = int(np.flatnonzero(frac)[0])
                fail(f"landmark {k} is {float(arr[k])!r}, not a whole vertex id")
        elif arr.dtype.kind not in "iu":
            fail(f"expected integers, got {arr.dtype.name}")
        ids = arr.astype(np.int64)
        bad = (ids < -1) | (ids >= n_points)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            fail(f"landmark {k} is vertex {int(ids[k])}, outside [-1, {n_points - 1}] "
                 f"({int(bad.sum())} out of range)")
        if (ids < 0).all():
            fail("every landmark is -1 (unused)")
        ids.setflags(write=False)
        return cls(ids=ids, origin=origin)

    @property
    def used(self) -> np.ndarray:
        """(68,) bool: the landmark has a vertex."""
        return self.ids >= 0

    def tolist(self) -> list[int]:
        return [int(i) for i in self.ids]
