"""Appearance descriptors for the SDM landmark cascade (numpy + OpenCV).

* :func:`orientation_integrals` turns a grey image into ``bins`` integral images of gradient
  magnitude, soft-binned by signed orientation (0..2π): the input of every descriptor.
* :func:`local_descriptors` are SIFT-like ``cells x cells x bins`` orientation histograms in a
  square patch around each point, read with four look-ups per cell from the integral images, each
  point's histogram L2-normalised, clipped at 0.2 and renormalised.
* :func:`grid_descriptor` is the same histogram over a regular grid covering a whole (small) image,
  plus the down-sampled intensities: the input of the coarse, global stages.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["orientation_integrals", "local_descriptors", "grid_descriptor"]


def orientation_integrals(image: np.ndarray, bins: int = 8, sigma: float = 1.0) -> np.ndarray:
    """Integral images of gradient magnitude per orientation bin.

    image : (H, W) uint8 or float -> (bins, H + 1, W + 1) float64 (cv2.integral layout: row 0 and
    column 0 are zero).
    """
    img = np.asarray(image, dtype=np.float32)
    if sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    mag, ang = cv2.cartToPolar(gx, gy)  # ang in [0, 2π)
    pos = ang * (bins / (2.0 * np.pi))
    fl = np.floor(pos)
    lo = fl.astype(np.int32)
    lo[lo >= bins] -= bins  # ang may round up to 2 pi
    hi = lo + 1
    hi[hi == bins] = 0
    w_hi = (pos - fl).astype(np.float32)
    h, w = img.shape
    n = h * w
    # each pixel's magnitude split between its two neighbouring bins (lo != hi for bins >= 2)
    chans = np.zeros(bins * n, np.float32)
    pix = np.arange(n, dtype=np.int64)
    chans[lo.ravel() * n + pix] = (mag * (1.0 - w_hi)).ravel()
    chans[hi.ravel() * n + pix] = (mag * w_hi).ravel()
    chans = chans.reshape(bins, h, w)
    out = np.empty((bins, h + 1, w + 1), np.float64)
    for b in range(bins):
        out[b] = cv2.integral(chans[b], sdepth=cv2.CV_64F)
    return out


def local_descriptors(
    integrals: np.ndarray, points: np.ndarray, patch: float, cells: int = 4
) -> np.ndarray:
    """SIFT-like descriptors around points.

    integrals : (bins, H + 1, W + 1) from :func:`orientation_integrals`
    points : (k, 2) float, x = col, y = row
    patch : side of the square patch in pixels (split into ``cells x cells`` cells)

    Returns
    -------
    (k * cells * cells * bins,) float32, each point's block L2-normalised (clipped at 0.2).
    Points whose patch leaves the image read the clamped border (zeros outside).
    """
    bins, hp1, wp1 = integrals.shape
    pts = np.asarray(points, dtype=np.float64)
    k = len(pts)
    step = patch / cells
    edges = np.arange(cells + 1) * step - patch / 2.0  # (cells+1,)
    # integral-image index of a cell edge = pixel edge + 1
    xs = np.rint(pts[:, 0:1] + 0.5 + edges[None, :]).astype(np.int64)
    ys = np.rint(pts[:, 1:2] + 0.5 + edges[None, :]).astype(np.int64)
    xs = np.clip(xs, 0, wp1 - 1)
    ys = np.clip(ys, 0, hp1 - 1)
    # corner sums: S[y1,x1] - S[y0,x1] - S[y1,x0] + S[y0,x0] for every cell
    y0, y1 = ys[:, :-1], ys[:, 1:]
    x0, x1 = xs[:, :-1], xs[:, 1:]
    flat = integrals.reshape(bins, -1)

    def at(yy, xx):  # yy (k, cy, 1), xx (k, 1, cx) -> (bins, k, cy, cx)
        return flat[:, (yy * wp1 + xx)]

    s = (
        at(y1[:, :, None], x1[:, None, :])
        - at(y0[:, :, None], x1[:, None, :])
        - at(y1[:, :, None], x0[:, None, :])
        + at(y0[:, :, None], x0[:, None, :])
    )  # (bins, k, cells, cells)
    d = np.transpose(s, (1, 2, 3, 0)).reshape(k, -1)
    d = np.maximum(d, 0.0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / (n + 1e-3 * (step * step) * 255.0 + 1e-9)
    d = np.minimum(d, 0.2)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.maximum(n, 1e-9)
    return d.astype(np.float32).ravel()


def grid_descriptor(
    image: np.ndarray, cells: int = 8, bins: int = 8, thumb: int = 16
) -> np.ndarray:
    """Global descriptor of a small square image.

    image : (S, S) uint8 -> (cells * cells * bins + thumb * thumb,) float32: orientation histograms
    on a ``cells x cells`` grid (each cell normalised), then the ``thumb x thumb`` area-averaged
    intensities scaled to [0, 1] minus their mean.
    """
    s = image.shape[0]
    integ = orientation_integrals(image, bins=bins, sigma=1.0)
    c = (np.arange(cells) + 0.5) * (s / cells) - 0.5
    cx, cy = np.meshgrid(c, c)
    pts = np.stack([cx.ravel(), cy.ravel()], axis=1)
    hog = local_descriptors(integ, pts, patch=s / cells, cells=1)
    th = cv2.resize(image, (thumb, thumb), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    th = th.ravel() - th.mean()
    return np.concatenate([hog, th]).astype(np.float32)
