"""Landmark overlays, PNG thumbnails, the contact sheet and the failure image (OpenCV drawing,
OpenImageIO writing).

Classes and colours (:data:`COLOURS`, legend on every image; none of them red except the one
that asks for action):

``detected``   green        a detection on a covered pixel, used as is
``moved``      blue         the ring search moved it onto the mesh (thin line from the detection)
``corrected``  cyan         the eye/mouth correction placed it on the lid/lip loop (a normal step)
``seeded``     magenta      a point the TD gave as a seed (``result.kind == "seeded"``: the
                            seeded nose tip and mouth corners, or every point when the
                            detector fell back to the mean shape placed on the seeds)
``authored``   white        a hand-authored id (primvar or landmarks JSON)
``disagrees``  red ring     an authored point far from where the detector puts it (line to the
                            detection): check that vertex
``unused``     grey ring    not used by the correspondence (jaw line, brow tips, off the mesh)

Overlays are drawn at ``scale`` times the render (2 by default: a 512 render gives a 1024 image)
so the index labels (one per point, beside it, away from the face's centre) stay readable.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from facedt_usd.errors import AuthoringError
from facedt_usd.review.png import write_png

__all__ = ["COLOURS", "LEGEND", "landmark_classes", "draw_landmarks", "write_thumbnail",
           "write_contact_sheet", "write_failure_image"]

#: RGB uint8 per class
COLOURS = {
    "detected": (60, 200, 80),
    "moved": (80, 130, 255),
    "corrected": (0, 205, 225),
    "seeded": (225, 80, 235),
    "authored": (245, 245, 245),
    "disagrees": (240, 40, 40),
    "unused": (150, 150, 150),
}
#: (class, legend text) in the order drawn in the legend
LEGEND = (
    ("detected", "detected"),
    ("moved", "moved onto mesh"),
    ("corrected", "corrected (loop)"),
    ("seeded", "seeded"),
    ("authored", "authored"),
    ("disagrees", "authored, detector disagrees"),
    ("unused", "unused"),
)
_DRAW_ORDER = ("unused", "detected", "moved", "corrected", "seeded", "authored", "disagrees")
_LEGEND_H = 26
#: the feature each point's label is pushed away from (eyes, outer and inner lip)
_GROUP_OF = {i: np.arange(36, 42) for i in range(36, 42)}
_GROUP_OF.update({i: np.arange(42, 48) for i in range(42, 48)})
_GROUP_OF.update({i: np.arange(48, 68) for i in range(48, 68)})


def landmark_classes(result, disagree=None) -> list:
    """(68,) list of class names (keys of :data:`COLOURS`) for a LandmarkResult.

    disagree : (68,) bool, optional  authored points the detector places elsewhere.
    """
    authored = result.view == "override" or getattr(result, "source", "") == "override"
    kind = getattr(result, "kind", None)
    seeded = (np.zeros(len(result.vertex_ids), bool) if kind is None
              else np.asarray(kind) == "seeded")
    dis = np.zeros(len(result.vertex_ids), bool) if disagree is None else np.asarray(disagree)
    out = []
    for i in range(len(result.vertex_ids)):
        if seeded[i] and not authored:  # shown even where the subset leaves it out (48, 54)
            out.append("seeded")
        elif not result.used[i]:
            out.append("unused")
        elif authored and dis[i]:
            out.append("disagrees")
        elif authored:
            out.append("authored")
        elif result.corrected[i]:
            out.append("corrected")
        elif result.moved[i]:
            out.append("moved")
        else:
            out.append("detected")
    return out


def _positions(result) -> np.ndarray:
    """(68, 2) float pixel where each point is drawn (final vertex when known)."""
    pos = np.asarray(result.refined, dtype=np.float64).copy()
    pos[(np.asarray(result.refined) < 0).any(axis=1)] = np.nan
    vp = getattr(result, "vertex_pixels", None)
    if vp is not None:
        vp = np.asarray(vp, dtype=np.float64)
        take = np.asarray(result.corrected, bool) & np.isfinite(vp).all(axis=1)
        pos[take] = vp[take]
    return pos


def _grey_rgb(grey, scale):
    img = np.repeat(np.asarray(grey, dtype=np.uint8)[:, :, None], 3, axis=2)
    if scale != 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(img)


def _pt(p, scale):
    return (int(round((p[0] + 0.5) * scale - 0.5)), int(round((p[1] + 0.5) * scale - 0.5)))


def draw_points(img, pos, classes, scale, labels=True, lines=None):
    """Draw classified points on an RGB image in place.

    pos : (68, 2) render pixels (NaN = none); classes : (68,) class names; lines : optional
    (68, 2) render pixels each point is joined to by a thin line of its class colour.
    """
    h = img.shape[0]
    radius = max(2, int(round(h / 300)))
    finite = np.isfinite(pos).all(axis=1)
    centre = np.nanmean(pos[finite], axis=0) if finite.any() else np.zeros(2)
    for cls in _DRAW_ORDER:
        col = COLOURS[cls]
        for i, c in enumerate(classes):
            if c != cls or not finite[i]:
                continue
            p = _pt(pos[i], scale)
            if lines is not None and np.isfinite(lines[i]).all():
                cv2.line(img, _pt(lines[i], scale), p, col, 1, cv2.LINE_AA)
            if cls in ("unused",):
                cv2.circle(img, p, radius, col, 1, cv2.LINE_AA)
            elif cls == "disagrees":
                cv2.circle(img, p, radius, COLOURS["authored"], -1, cv2.LINE_AA)
                cv2.circle(img, p, radius * 2 + 1, col, 2, cv2.LINE_AA)
            else:
                cv2.circle(img, p, radius + 1, (20, 20, 20), -1, cv2.LINE_AA)
                cv2.circle(img, p, radius, col, -1, cv2.LINE_AA)
    if labels:
        fs = 0.36 if h <= 1200 else 0.5
        for i in range(len(classes)):
            if not finite[i]:
                continue
            # away from the centre of the point's own feature (eye, mouth) or of the face
            grp = _GROUP_OF.get(i)
            gc = centre
            if grp is not None and finite[grp].any():
                gc = pos[grp][finite[grp]].mean(axis=0)
            d = pos[i] - gc
            if 60 <= i < 68:  # inner lip: labels inside the mouth, clear of the outer lip's
                d = -d * np.array([0.3, 1.0])
            n = float(np.hypot(*d)) or 1.0
            q = pos[i] + d / n * (3.0 + 6.0 / scale)
            x, y = _pt(q, scale)
            txt = str(i)
            (tw, th), _ = cv2.getTextSize(txt, cv2.FONT_HERSHEY_SIMPLEX, fs, 1)
            x = x if d[0] >= 0 else x - tw
            y = y + th if d[1] >= 0 else y
            cv2.putText(img, txt, (x, y), cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), 3,
                        cv2.LINE_AA)
            cv2.putText(img, txt, (x, y), cv2.FONT_HERSHEY_SIMPLEX, fs, (10, 20, 90), 1,
                        cv2.LINE_AA)
    return img


def draw_landmarks(grey: np.ndarray, result, scale: int = 1, labels: bool = False,
                   disagree=None, detections=None) -> np.ndarray:
    """Colour-coded overlay.

    grey : (H, W) uint8 render -> (H*scale, W*scale, 3) uint8 RGB.
    disagree : (68,) bool authored points the detector places elsewhere; detections : (68, 2)
    where it places them (a red line joins each disagreeing point to its detection).
    """
    img = _grey_rgb(grey, scale)
    classes = landmark_classes(result, disagree)
    pos = _positions(result)
    lines = np.full_like(pos, np.nan)
    det = np.asarray(result.detected, dtype=np.float64)
    mv = np.array([c == "moved" for c in classes])
    lines[mv] = det[mv]
    if disagree is not None and detections is not None:
        dis = np.asarray(disagree, bool)
        lines[dis] = np.asarray(detections, dtype=np.float64)[dis]
    return draw_points(img, pos, classes, scale, labels=labels, lines=lines)


def legend_strip(width: int, classes=None) -> np.ndarray:
    """(26, width, 3) uint8 legend of the classes (all of :data:`LEGEND` by default)."""
    strip = np.full((_LEGEND_H, width, 3), 28, np.uint8)
    x = 8
    for cls, text in LEGEND:
        if classes is not None and cls not in classes:
            continue
        col = COLOURS[cls]
        if cls in ("unused",):
            cv2.circle(strip, (x + 5, 13), 5, col, 1, cv2.LINE_AA)
        elif cls == "disagrees":
            cv2.circle(strip, (x + 5, 13), 3, COLOURS["authored"], -1, cv2.LINE_AA)
            cv2.circle(strip, (x + 5, 13), 7, col, 2, cv2.LINE_AA)
        else:
            cv2.circle(strip, (x + 5, 13), 5, col, -1, cv2.LINE_AA)
        cv2.putText(strip, text, (x + 15, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (230, 230, 230),
                    1, cv2.LINE_AA)
        (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.42, 1)
        x += tw + 32
        if x > width - 60:
            break
    return strip


def _title(img, text):
    if text:
        cv2.rectangle(img, (0, 0), (img.shape[1], 26), (28, 28, 28), -1)
        cv2.putText(img, str(text)[:110], (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 255), 1, cv2.LINE_AA)


def write_thumbnail(png_path, result, title: str = "", scale: int = 2, labels: bool = True,
                    disagree=None, detections=None, legend: bool = True) -> np.ndarray:
    """PNG of a LandmarkResult: the overlay (``scale`` x the render), optionally index labels,
    a title bar and the legend below; returns the RGB image."""
    img = draw_landmarks(result.raster.image, result, scale=scale, labels=labels,
                         disagree=disagree, detections=detections)
    _title(img, title)
    if legend:
        img = np.concatenate([img, legend_strip(img.shape[1])], axis=0)
    write_png(png_path, img)
    return img


def write_contact_sheet(png_path, thumbnails, columns: int = 0, cell: int = 512) -> None:
    """Tile PNG thumbnails into one sheet: each title printed once above its tile, one legend
    at the bottom.

    thumbnails : list of (title, png_path) (the images without a title bar of their own);
    a missing file becomes a grey cell saying so.
    columns : 0 = at most 3 per row. cell : side of each tile in pixels.
    """
    items = list(thumbnails)
    if not items:
        raise AuthoringError("contact sheet needs at least one thumbnail", prim=str(png_path))
    cols = columns or min(3, len(items))
    rows = int(math.ceil(len(items) / cols))
    bar = 24
    sheet = np.full((rows * (cell + bar), cols * cell, 3), 28, np.uint8)
    for k, (title, p) in enumerate(items):
        r, c = divmod(k, cols)
        y0, x0 = r * (cell + bar), c * cell
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            tile = np.full((cell, cell, 3), 60, np.uint8)
            cv2.putText(tile, "missing", (8, cell // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 255, 255), 1, cv2.LINE_AA)
        else:
            tile = cv2.resize(bgr[:, :, ::-1], (cell, cell), interpolation=cv2.INTER_AREA)
        sheet[y0 + bar:y0 + bar + cell, x0:x0 + cell] = tile
        cv2.putText(sheet, str(title)[:int(cell / 8)], (x0 + 6, y0 + 17),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    sheet = np.concatenate([sheet, legend_strip(sheet.shape[1])], axis=0)
    write_png(png_path, sheet)


def write_failure_image(png_path, raster, points=None, confidence: float = 0.0, view: str = "",
                        views_tried=(), min_confidence: float | None = None,
                        title: str = "", scale: int = 2) -> np.ndarray:
    """Review image of a face whose landmarks were refused: the best view tried, its candidate
    points (orange rings, indexed), its score against the threshold, every view's score.

    raster : Raster of the best view; points : (68, 2) render pixels or None.
    Returns the RGB image written to ``png_path``.
    """
    img = _grey_rgb(raster.image, scale)
    h, w = img.shape[:2]
    if points is not None:
        pos = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        orange = (255, 160, 40)
        radius = max(3, int(round(h / 300)))
        for i, p in enumerate(pos):
            if np.isfinite(p).all():
                q = _pt(p, scale)
                cv2.circle(img, q, radius, orange, 1, cv2.LINE_AA)
                cv2.putText(img, str(i), (q[0] + radius + 1, q[1] - radius),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.3, orange, 1, cv2.LINE_AA)
    thr = "" if min_confidence is None else f" < landmarks.min_confidence {min_confidence:.2f}"
    _title(img, f"{title}  NO FACE ACCEPTED: best view {view or '?'}, score "
                f"{float(confidence):.2f}{thr}")
    lines = [f"{v.get('view', '?')}: {float(v.get('confidence', 0.0)):.2f}"
             for v in list(views_tried)[:16]]
    y = 46
    for line in lines:
        cv2.putText(img, line, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 3,
                    cv2.LINE_AA)
        cv2.putText(img, line, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 220, 120), 1,
                    cv2.LINE_AA)
        y += 18
    foot = np.full((_LEGEND_H, w, 3), 28, np.uint8)
    cv2.circle(foot, (13, 13), 5, (255, 160, 40), 1, cv2.LINE_AA)
    cv2.putText(foot, "the detector's best candidate points (refused); author "
                "primvars:facedt:landmarks or pass a landmarks JSON", (26, 18),
                cv2.FONT_HERSHEY_SIMPLEX, 0.42, (230, 230, 230), 1, cv2.LINE_AA)
    img = np.concatenate([img, foot], axis=0)
    write_png(png_path, img)
    return img
