"""Landmark overlay (paper Figure 2 colour code) and PNG thumbnails, drawn with OpenCV.

Colours: a detection on a covered pixel green, a point the ring search moved blue (with a thin
line from where it was detected), a point the eye/mouth correction changed red, a point not used
by the correspondence grey.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from facedt_usd.errors import AuthoringError

__all__ = ["COLOURS", "landmark_classes", "draw_landmarks", "write_thumbnail",
           "write_contact_sheet", "write_png_atomic"]

#: RGB uint8 per class
COLOURS = {
    "valid": (40, 220, 40),
    "moved": (40, 110, 255),
    "corrected": (235, 40, 40),
    "unused": (150, 150, 150),
}


def landmark_classes(result) -> list:
    """(68,) list of class names (keys of :data:`COLOURS`) for a LandmarkResult."""
    out = []
    for i in range(len(result.vertex_ids)):
        if not result.used[i]:
            out.append("unused")
        elif result.corrected[i]:
            out.append("corrected")
        elif result.moved[i]:
            out.append("moved")
        else:
            out.append("valid")
    return out


def _positions(result) -> np.ndarray:
    """(68, 2) float pixel where each point is drawn (final vertex when known)."""
    pos = np.asarray(result.refined, dtype=np.float64).copy()
    pos[(result.refined < 0).any(axis=1)] = np.nan
    vp = getattr(result, "vertex_pixels", None)
    if vp is not None:
        vp = np.asarray(vp, dtype=np.float64)
        take = np.asarray(result.corrected, bool) & np.isfinite(vp).all(axis=1)
        pos[take] = vp[take]
    return pos


def draw_landmarks(grey: np.ndarray, result, scale: int = 1) -> np.ndarray:
    """Colour-coded overlay.

    grey : (H, W) uint8 render -> (H*scale, W*scale, 3) uint8 RGB.
    """
    img = np.repeat(np.asarray(grey, dtype=np.uint8)[:, :, None], 3, axis=2)
    if scale != 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    img = np.ascontiguousarray(img)
    h = img.shape[0]
    radius = max(2, int(round(h / 256)))
    classes = landmark_classes(result)
    pos = _positions(result)
    det = np.asarray(result.detected, dtype=np.float64)

    def pt(p):
        return (int(round((p[0] + 0.5) * scale - 0.5)), int(round((p[1] + 0.5) * scale - 0.5)))

    order = ("unused", "valid", "moved", "corrected")  # later classes drawn on top
    for cls in order:
        for i, c in enumerate(classes):
            if c != cls or not np.isfinite(pos[i]).all():
                continue
            if cls == "moved" and np.isfinite(det[i]).all():
                cv2.line(img, pt(det[i]), pt(pos[i]), COLOURS["moved"], 1, cv2.LINE_AA)
            cv2.circle(img, pt(pos[i]), radius, COLOURS[cls], -1, cv2.LINE_AA)
    return img


def default_mode(path) -> None:
    """Give a mkstemp file (0600) the permissions a plain ``open`` would (0666 & ~umask)."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


def write_png_atomic(path, rgb: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB as PNG: temp file in the same folder, then os.replace."""
    path = Path(path)
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise AuthoringError("OpenCV could not encode the PNG", prim=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(buf.tobytes())
        default_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _title(img, text):
    if text:
        cv2.putText(img, str(text)[:60], (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 255), 1, cv2.LINE_AA)


def write_thumbnail(png_path, result, title: str = "") -> np.ndarray:
    """PNG thumbnail of a LandmarkResult (the overlay plus a title); returns the RGB image."""
    img = draw_landmarks(result.raster.image, result)
    _title(img, title)
    write_png_atomic(png_path, img)
    return img


def write_contact_sheet(png_path, thumbnails, columns: int = 0, cell: int = 256) -> None:
    """Tile PNG thumbnails into one sheet.

    thumbnails : list of (title, png_path); a missing file becomes a grey cell saying so.
    columns : 0 = about square. cell : side of each tile in pixels.
    """
    items = list(thumbnails)
    if not items:
        raise AuthoringError("contact sheet needs at least one thumbnail", prim=str(png_path))
    cols = columns or int(math.ceil(math.sqrt(len(items))))
    rows = int(math.ceil(len(items) / cols))
    sheet = np.zeros((rows * (cell + 20), cols * cell, 3), dtype=np.uint8)
    for k, (title, p) in enumerate(items):
        r, c = divmod(k, cols)
        y0, x0 = r * (cell + 20), c * cell
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            tile = np.full((cell, cell, 3), 60, np.uint8)
            cv2.putText(tile, "missing", (8, cell // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 255, 255), 1, cv2.LINE_AA)
        else:
            tile = cv2.resize(bgr[:, :, ::-1], (cell, cell), interpolation=cv2.INTER_AREA)
        sheet[y0 + 20:y0 + 20 + cell, x0:x0 + cell] = tile
        cv2.putText(sheet, str(title)[:36], (x0 + 4, y0 + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (255, 255, 255), 1, cv2.LINE_AA)
    write_png_atomic(png_path, sheet)
