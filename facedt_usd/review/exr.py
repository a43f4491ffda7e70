"""Multi-part review EXR of one face (OpenImageIO 3.2).

Parts, in order (see docs/review.md):

``beauty``     R, G, B, A half: the grey render the detector saw, premultiplied (A = coverage)
``landmarks``  R, G, B, A half: the render with the colour-coded landmarks (paper Figure 2)
``ids``        faceId uint32: triangle index per pixel (into the rendered triangles), empty =
               0xFFFFFFFF, written from uint32 data so no value is normalized
``aovs``       bary.R, bary.G, bary.B, Z, N.X, N.Y, N.Z float: barycentrics, depth, canonical
               normal. Z follows the compositing convention (OpenEXR's "distance from the
               viewer", as deep images define it): the distance from the orthographic camera's
               image plane along the view axis, positive, larger = farther, in canonical units
               (the face is 2 wide); the camera plane sits at canonical Z =
               ``facedt:cameraZ`` (one unit in front of the nearest covered pixel, rounded up to
               a whole unit); empty pixels are +inf, so a depth-merge keeps anything in front.

faceId has a part of its own: OpenImageIO's Python ``write_image`` takes one buffer type and
converts it to each channel's format, so a uint32 channel beside float channels would be
converted (normalized) from float data; alone in its part it is written from uint32 exactly.

The ``beauty`` part carries the typed attributes: ``facedt:detected`` and ``facedt:refined``
(``float[136]``, x0 y0 x1 y1 ... in pixels, NaN = none), ``facedt:vertexIds``,
``facedt:used`` / ``facedt:corrected`` / ``facedt:moved`` (strings: comma-separated ids, and 68
characters of 0/1; EXR has no int-array attribute), ``facedt:confidence`` (float),
``facedt:view``, ``facedt:title`` and ``facedt:meta:<key>`` (strings), ``facedt:cameraZ``
(float). Every part is
declared when the file is opened, then each is written after ``AppendSubimage``. OpenImageIO's
``DateTime`` is blanked so the bytes depend on the content only. The file is written under a
temporary name in the same folder and renamed into place.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from facedt_usd.errors import AuthoringError
from facedt_usd.review.png import write_image
from facedt_usd.review.thumbnail import draw_landmarks, write_thumbnail

__all__ = ["write_face_review", "read_face_review", "camera_depth", "PARTS", "EMPTY_ID",
           "EMPTY_Z"]

log = logging.getLogger(__name__)

EMPTY_ID = 0xFFFFFFFF
#: Z of an empty pixel (nothing hit: infinitely far)
EMPTY_Z = np.inf
PARTS = {
    "beauty": ("R", "G", "B", "A"),
    "landmarks": ("R", "G", "B", "A"),
    "ids": ("faceId",),
    "aovs": ("bary.R", "bary.G", "bary.B", "Z", "N.X", "N.Y", "N.Z"),
}


def _spec(name, w, h, channels, fmt, alpha=-1, z=-1):
    spec = oiio.ImageSpec(w, h, len(channels), fmt)
    spec.channelnames = channels
    spec.alpha_channel = alpha
    spec.z_channel = z
    spec.attribute("name", name)
    spec.attribute("compression", "zip")
    spec.attribute("DateTime", "")  # blank: OpenImageIO would stamp the write time
    return spec


def _flat(points) -> tuple:
    a = np.asarray(points, dtype=np.float32).reshape(-1)
    return tuple(float(v) for v in a)


def camera_depth(raster) -> tuple[np.ndarray, float]:
    """(H, W) float32 distance from the camera plane (+inf where empty) and the plane's
    canonical Z. The raster's depth is canonical Z (larger = nearer, camera at +Z)."""
    valid = raster.valid
    z = np.asarray(raster.depth, dtype=np.float64)
    cam = float(np.floor(z[valid].max()) + 2.0) if valid.any() else 1.0
    out = np.where(valid, cam - z, EMPTY_Z).astype(np.float32)
    return out, cam


def _attributes(spec, result, title, metadata, camera_z=0.0):
    spec.attribute("facedt:detected", oiio.TypeDesc("float[136]"), _flat(result.detected))
    ref = np.asarray(result.refined, dtype=np.float64).copy()
    ref[(np.asarray(result.refined) < 0).any(axis=1)] = np.nan
    spec.attribute("facedt:refined", oiio.TypeDesc("float[136]"), _flat(ref))
    # EXR has no int-array attribute type (OpenImageIO drops int[68] silently): ids go in a
    # comma-separated string (exact for any mesh size), flags in a string of 0/1
    spec.attribute("facedt:vertexIds",
                   ",".join(str(int(v)) for v in np.asarray(result.vertex_ids)))
    for key, arr in (("used", result.used), ("corrected", result.corrected),
                     ("moved", result.moved)):
        spec.attribute(f"facedt:{key}", "".join("1" if v else "0" for v in np.asarray(arr)))
    spec.attribute("facedt:confidence", float(result.confidence))
    spec.attribute("facedt:view", str(result.view))
    spec.attribute("facedt:title", str(title))
    spec.attribute("facedt:cameraZ", float(camera_z))
    for key in sorted(metadata or {}):
        spec.attribute(f"facedt:meta:{key}", str(metadata[key]))


def _rgba(rgb01, alpha):
    """Premultiplied (H, W, 4) float16."""
    a = alpha.astype(np.float32)[:, :, None]
    return np.concatenate([rgb01 * a, a], axis=2).astype(np.float16)


def write_face_review(exr_path, png_path, result, title: str, metadata: dict,
                      points_png=None, disagree=None, detections=None) -> None:
    """Write the review EXR (four parts) and the PNG thumbnails of one face.

    Parameters
    ----------
    exr_path, png_path : str or Path (png_path may be None to skip the thumbnail: the overlay
        at twice the render's size, index labels, title bar, legend)
    result : LandmarkResult
    title : str  shown on the thumbnail, stored as ``facedt:title``
    metadata : dict  str -> any, stored as ``facedt:meta:<key>`` strings
    points_png : str or Path, optional  the same overlay without labels, title or legend (the
        HTML page's "labels off" image and the contact sheet's tile)
    disagree, detections : (68,) bool and (68, 2) pixels, optional: authored points the
        detector places elsewhere, and where (marked on every overlay)

    Raises
    ------
    AuthoringError
        OpenImageIO could not write the file.
    """
    exr_path = Path(exr_path)
    r = result.raster
    h, w = r.face_id.shape
    cov = r.valid
    grey = r.image.astype(np.float32) / 255.0
    beauty = _rgba(np.repeat(grey[:, :, None], 3, axis=2), cov)
    overlay = draw_landmarks(r.image, result, disagree=disagree,
                             detections=detections).astype(np.float32) / 255.0
    lmk = _rgba(overlay, np.ones_like(cov))  # points may sit off the surface: opaque part
    ids = np.where(r.face_id >= 0, r.face_id.astype(np.int64), EMPTY_ID).astype(np.uint32)
    zdist, camera_z = camera_depth(r)
    aovs = np.concatenate([r.bary.astype(np.float32), zdist[:, :, None],
                           r.normal.astype(np.float32)], axis=2)
    specs = [
        _spec("beauty", w, h, PARTS["beauty"], oiio.HALF, alpha=3),
        _spec("landmarks", w, h, PARTS["landmarks"], oiio.HALF, alpha=3),
        _spec("ids", w, h, PARTS["ids"], oiio.UINT32),
        _spec("aovs", w, h, PARTS["aovs"], oiio.FLOAT, z=3),
    ]
    _attributes(specs[0], result, title, metadata, camera_z)
    data = [beauty, lmk, ids[:, :, None], aovs]

    write_image(exr_path, specs, data, "review EXR")
    log.debug("wrote %s", exr_path)
    if png_path is not None:
        write_thumbnail(png_path, result, title, disagree=disagree, detections=detections)
    if points_png is not None:
        write_thumbnail(points_png, result, "", labels=False, legend=False, disagree=disagree,
                        detections=detections)


def read_face_review(exr_path) -> dict:
    """Read a review EXR back: ``{"parts": {part: {channel: (H, W) array}}, "attributes":
    {name: value}}`` (the beauty part's attributes). Channels are looked up by name; faceId
    comes back as uint32, the rest as float32."""
    inp = oiio.ImageInput.open(str(exr_path))
    if inp is None:
        raise AuthoringError(f"cannot open: {oiio.geterror()}", prim=str(exr_path))
    parts, attrs = {}, {}
    try:
        k = 0
        while inp.seek_subimage(k, 0):
            spec = inp.spec()
            name = spec.getattribute("name") or f"part{k}"
            chans = {}
            for ch in spec.channelnames:
                ci = spec.channelindex(ch)
                fmt = "uint32" if ch == "faceId" else "float"
                px = inp.read_image(k, 0, ci, ci + 1, fmt)
                if px is None:
                    raise AuthoringError(f"cannot read {name}.{ch}: {inp.geterror()}",
                                         prim=str(exr_path))
                chans[ch] = np.asarray(px).reshape(spec.height, spec.width)
            parts[name] = chans
            if k == 0:
                attrs = {a.name: a.value for a in spec.extra_attribs}
            k += 1
    finally:
        inp.close()
    return {"parts": parts, "attributes": attrs}
