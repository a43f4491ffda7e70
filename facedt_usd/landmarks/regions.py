"""Region refinement: high-resolution local stages after the SDM cascade (numpy + OpenCV).

The global cascade (:mod:`sdm`) reads the face in a 160 px frame and regresses all 68 points
from all 68 descriptors at once. Its last stages are limited by descriptor noise (they pick the
largest ridge factor offered). A *region* refines one group of points on its own:

* the image is warped into a small square frame by the face similarity of the current shape
  (current 68 points -> the model's mean shape in the fine frame), magnified by the region's
  ``scale`` (4 for an eye: the eye is read at four times the fine frame's resolution, about
  twice the native resolution of a 512 px render) and centred on the region's points;
* the frame is fixed for the region (computed once from the shape entering it); each of its
  linear stages reads SIFT-like descriptors at the region's points only (``patches`` shrink
  stage to stage) and updates those points (ridge regression, few hundred to few thousand
  dimensions instead of 8704: far less variance per output);
* left/right regions (an eye, a brow) are one model trained on the subject's right side: the
  left side is refined on the mirrored image with the mirrored shape (iBUG permutation), so both
  sides share the data. A self-symmetric region (the mouth) runs on the image and on its mirror
  and averages the two (test-time augmentation).

Warps that shrink by more than 1/0.8 area-average the image first, in training and at
inference, so renders of any resolution give descriptors at the trained scale.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from facedt_usd.landmarks.features import local_descriptors, orientation_integrals
from facedt_usd.landmarks.ibug import MIRROR, mirror_points
from facedt_usd.landmarks.warp import apply_affine, invert_affine, similarity, warp_image

__all__ = ["Region", "region_frame", "region_integrals", "refine_one",
           "refine_regions"]

@dataclass
class Region:
    """One trained region: points ``idx`` (k,), frame ``size`` px at ``scale`` x the fine frame.

    ``stages`` are :class:`sdm.LinearStage` (k*128 -> 2k, update in frame px), ``patches`` their
    patch sides (frame px). ``paired``: the region is the subject's right side of a left/right
    pair (the left side is refined on the mirrored image).
    """

    name: str
    idx: np.ndarray
    scale: float
    size: int
    paired: bool
    patches: list = field(default_factory=list)
    stages: list = field(default_factory=list)


def region_frame(shape: np.ndarray, mean_shape: np.ndarray, idx, scale: float,
                 size: int) -> np.ndarray:
    """(2, 3) map image -> region frame for ``shape`` (68, 2).

    The face similarity of ``shape`` onto ``mean_shape`` (68, 2) (fine frame), magnified by
    ``scale``, translated so the centroid of ``shape[idx]`` lands on the frame centre.
    """
    m = similarity(shape, mean_shape) * float(scale)
    c = apply_affine(m, shape[np.asarray(idx)]).mean(axis=0)
    m[:, 2] += (size - 1) / 2.0 - c
    return m


def region_integrals(image: np.ndarray, m: np.ndarray, size: int) -> np.ndarray:
    """Orientation integrals (8, size+1, size+1) of ``image`` (H, W) uint8 warped by ``m``."""
    return orientation_integrals(warp_image(image, m, size, prefilter=True))


def refine_one(region: Region, image: np.ndarray, shape: np.ndarray,
                mean_shape: np.ndarray) -> np.ndarray:
    """Region points refined on ``image``: returns (k, 2) image coordinates."""
    m = region_frame(shape, mean_shape, region.idx, region.scale, region.size)
    integ = region_integrals(image, m, region.size)
    local = apply_affine(m, shape[region.idx])
    for st, patch in zip(region.stages, region.patches):
        local = local + st(local_descriptors(integ, local, patch)).reshape(-1, 2)
    return apply_affine(invert_affine(m), local)


def refine_regions(regions: list, image: np.ndarray, shape: np.ndarray, mean_shape: np.ndarray,
                   flipped: np.ndarray | None = None, skipped: list | None = None,
                   max_move: float = 0.12) -> np.ndarray:
    """Apply every region to ``shape`` (68, 2) on ``image`` (H, W) uint8 -> (68, 2).

    ``flipped`` is ``image[:, ::-1]`` if already made (the left side of paired regions and the
    mirror pass of the others run on it). A region (or one side of a paired one) that would move
    its points by more than ``max_move`` x the outer-eye distance (mean over its points;
    ``LandmarkConfig.region_max_move``) keeps them; its name (``"eye"``, ``"eye (left)"``) is
    appended to ``skipped`` if given.
    """
    out = np.array(shape, dtype=np.float64)
    if not regions:
        return out
    w = image.shape[1]
    if flipped is None:
        flipped = np.ascontiguousarray(image[:, ::-1])
    mshape = mirror_points(shape, w)
    limit = float(max_move) * float(np.linalg.norm(out[36] - out[45]))

    def accept(idx, new, name):
        if np.linalg.norm(new - out[idx], axis=1).mean() <= limit:
            out[idx] = new
        elif skipped is not None:
            skipped.append(name)

    for r in regions:
        direct = refine_one(r, image, shape, mean_shape)
        mirrored = np.array(mshape)
        mirrored[r.idx] = refine_one(r, flipped, mshape, mean_shape)
        back = mirror_points(mirrored, w)
        if r.paired:  # right side from the image, left side from the mirror
            left = MIRROR[r.idx]
            accept(r.idx, direct, r.name)
            accept(left, back[left], f"{r.name} (left)")
        else:
            accept(r.idx, 0.5 * (direct + back[r.idx]), r.name)
    return out
