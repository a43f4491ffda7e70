"""Deformation transfer of a shape set onto a target face (Sumner & Popović 2004).

Modules, in the order the data passes them:

* :mod:`~facedt_usd.transfer.correspondence` — fit the source neutral onto the target (§5) and
  pair their triangles;
* :mod:`~facedt_usd.transfer.solver` — :class:`TransferSolver`: factor the target's normal
  matrix once, solve every shape (§3-4);
* :mod:`~facedt_usd.transfer.pieces` — faces of several pieces: skin, rigid pieces (eyes,
  teeth), pieces that follow the skin, static anchors and low-motion guides;
* :mod:`~facedt_usd.transfer.driver` — :func:`transfer_shapes`, the whole transfer onto one
  target (the entry the pipeline calls);
* :mod:`~facedt_usd.transfer.sparse` — the gradient operator and the sparse factorization.

Shared geometry kernels (normals, frames, closest points) are in :mod:`facedt_usd.geometry`.
"""

from facedt_usd.transfer.correspondence import (
    Correspondence,
    align_similarity,
    build_correspondence,
    triangle_map,
)
from facedt_usd.transfer.driver import TransferOutput, transfer_shapes
from facedt_usd.transfer.pieces import Pieces, kabsch, match_pieces, split_pieces
from facedt_usd.transfer.solver import TransferSolver

__all__ = [
    "Correspondence", "align_similarity", "build_correspondence", "triangle_map",
    "TransferOutput", "transfer_shapes", "Pieces", "kabsch", "match_pieces", "split_pieces",
    "TransferSolver",
]
