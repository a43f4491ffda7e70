"""2D similarity and image-warp helpers shared by the SDM cascade and its region stages."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["similarity", "apply_affine", "invert_affine", "extent", "warp_image"]


def similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares similarity (2, 3) mapping src (k, 2) onto dst (k, 2) (Umeyama, no flip)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    var = (a * a).sum()
    sxx = (a * b).sum()
    cross = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum()
    ang = np.arctan2(cross, sxx)
    s = np.hypot(sxx, cross) / max(var, 1e-12)
    r = s * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    return np.hstack([r, (md - r @ ms)[:, None]])


def apply_affine(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``pts`` (k, 2) mapped by ``m`` (2, 3) -> (k, 2)."""
    return pts @ m[:, :2].T + m[:, 2]


def invert_affine(m: np.ndarray) -> np.ndarray:
    """Inverse of the (2, 3) affine map ``m``."""
    return cv2.invertAffineTransform(m)


def extent(shape: np.ndarray) -> float:
    """Largest side of the bounding box of ``shape`` (k, 2)."""
    return float(max(np.ptp(shape, axis=0)))


def warp_image(image: np.ndarray, m: np.ndarray, size: int, prefilter: bool) -> np.ndarray:
    """``image`` (H, W) uint8 warped by ``m`` (2, 3) into a (size, size) image.

    With ``prefilter``, a warp that shrinks by more than 1/0.8 first area-averages the image
    down to about the target scale (warpAffine itself only interpolates, which aliases), so a
    large render yields the same descriptors as renders near scale 1.
    """
    s = float(np.sqrt(abs(np.linalg.det(m[:, :2]))))
    if s < 0.8 and prefilter:
        h, w = image.shape
        nw, nh = max(int(round(w * s)), 1), max(int(round(h * s)), 1)
        small = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
        # small pixel x' = (x + 0.5) * nw / w - 0.5  ->  x = (x' + 0.5) * w / nw - 0.5
        fx, fy = w / nw, h / nh
        up = np.array([[fx, 0.0, 0.5 * fx - 0.5], [0.0, fy, 0.5 * fy - 0.5], [0.0, 0.0, 1.0]])
        m = m @ up
        image = small
    return cv2.warpAffine(image, m, (size, size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
