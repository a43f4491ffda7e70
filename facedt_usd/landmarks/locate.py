"""One face's whole landmark step: render, detect, ring search, lift, correct, subset.

The face is rendered from +Z of the canonical frame. When the detector's confidence is below
``LandmarkConfig.min_confidence`` (or ``try_orientations`` is set), other views are tried: the
canonical points rotated so each axis direction faces the camera (a wrong front or up axis in the
scene), then small yaw and pitch steps around the best of those. The best-scoring view is kept;
its rotation is :attr:`LandmarkResult.view_rotation` (row-vector convention,
``view_points = canonical_points @ R``) so the caller can re-orient its canonical frame. Vertex
ids always refer to the mesh, whatever the view.

Points that end on another piece than the skin (the largest-area connected piece, or the
``visibility_mask`` triangles) but within ``LandmarkConfig.skin_snap`` of the face size of a skin
vertex move to that skin vertex: a thin shell lying on the lid margin (tear line, occlusion mesh,
eyelashes) or an eyeball seen through the lids catches the lift of most eye points, and the
correspondence needs markers on the skin, which it deforms (a marker on a shell would make the
shell a piece of the skin of its own). Points farther from the skin stay where they are.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

from facedt_usd.errors import LandmarkError, MeshError
from facedt_usd.frame import rotation_to_canonical
from facedt_usd.landmarks.correct import correct_eyes_mouth, vertex_visibility
from facedt_usd.landmarks.dense import (
    copy_raster,
    drawing,
    in_boxes,
    lift_mask,
    region_boxes,
    view_boxes,
    view_frame,
    window_render,
)
from facedt_usd.landmarks.facing import ViewCheck, check_view, outward_triangles, surface_facing
from facedt_usd.landmarks.ibug import N_LANDMARKS
from facedt_usd.landmarks.ibug import mask as subset_mask
from facedt_usd.landmarks.ids import LandmarkIds
from facedt_usd.landmarks.proxy import bounds, box_mask, triangle_boxes, window_triangles
from facedt_usd.landmarks.refine import lift_to_vertices, occluding_edge_snap, ring_search
from facedt_usd.landmarks.seeds import SEED_LANDMARK, Seeds, seed_error, seed_view
from facedt_usd.mesh import triangle_normals
from facedt_usd.raster import Raster, render
from facedt_usd.worn import eye_distance, worn_pieces

__all__ = ["LandmarkResult", "locate_landmarks", "candidate_views"]

log = logging.getLogger(__name__)

# (name, front direction in the canonical frame, up direction): the axis views
_AXIS_VIEWS = (
    ("+Z", (0, 0, 1), (0, 1, 0)),
    ("-Z", (0, 0, -1), (0, 1, 0)),
    ("+X", (1, 0, 0), (0, 1, 0)),
    ("-X", (-1, 0, 0), (0, 1, 0)),
    ("-Y up+Z", (0, -1, 0), (0, 0, 1)),  # a Z-up face read as Y-up
    ("+Y up+Z", (0, 1, 0), (0, 0, 1)),
    ("-Y up-Z", (0, -1, 0), (0, 0, -1)),
    ("+Y up-Z", (0, 1, 0), (0, 0, -1)),
    # a Z-up face turned to look along X, read as Y-up; then upside-down faces
    ("+X up+Z", (1, 0, 0), (0, 0, 1)),
    ("-X up+Z", (-1, 0, 0), (0, 0, 1)),
    ("+X up-Z", (1, 0, 0), (0, 0, -1)),
    ("-X up-Z", (-1, 0, 0), (0, 0, -1)),
    ("+Z up-Y", (0, 0, 1), (0, -1, 0)),
    ("-Z up-Y", (0, 0, -1), (0, -1, 0)),
    ("+X up-Y", (1, 0, 0), (0, -1, 0)),
    ("-X up-Y", (-1, 0, 0), (0, -1, 0)),
)
_STEPS = (("yaw", 10.0), ("yaw", -10.0), ("yaw", 20.0), ("yaw", -20.0),
          ("pitch", 10.0), ("pitch", -10.0))
#: the turns tried round a view along the way an open sheet faces: its area-weighted normal is
#: off the face's front mostly up or down (a scan holds more forehead than chin, or the other
#: way; left and right are alike): MakeHuman's scan turned 25° reads 0.75-0.83 pitched 20°
#: down from it at every yaw of ±20°, 0.0-0.6 square on
_FACING_STEPS = (("pitch", 10.0), ("pitch", -10.0), ("pitch", 20.0), ("pitch", -20.0),
                 ("yaw", 10.0), ("yaw", -10.0))


@dataclass(frozen=True, eq=False)
class LandmarkResult:
    """Landmarks of one face.

    detected : (68, 2) float64
        Detector pixels (x = col, y = row); for authored ids, where the vertices project (NaN =
        unused).
    refined : (68, 2) int64
        Pixels after the ring search; -1 where unused.
    moved : (68,) bool
        The ring search moved the point.
    vertex_ids : (68,) int64
        Mesh vertex ids after lift and correction; -1 = none.
    corrected : (68,) bool
        Changed by the eye/mouth correction.
    used : (68,) bool
        Feeds the correspondence (subset and on the mesh).
    confidence : float
        Detector confidence of the view kept (1 for authored ids).
    view : str
        View used (``"+Z"``, ``"+Z yaw+10"``, ``"override"``, ...).
    raster : Raster
        The render the pixels live on.
    source : str
        ``"detector"`` or ``"override"`` (authored ids).
    view_rotation : (3, 3) float64
        Row-vector rotation of the view: ``view_points = canonical_points @ view_rotation``.
    vertex_pixels : (68, 2) float64
        Where each final vertex projects in ``raster`` (NaN = none).
    views_tried : list of {"view": str, "confidence": float}
        Every view rendered, in order.
    correction : dict
        Region (``"eye_right"``, ``"eye_left"``, ``"mouth"``) -> ``"corrected ..."`` or why it was
        left alone.
    moved_onto_skin : (k,) int64
        Landmarks moved from a shell onto the nearest skin vertex.
    not_found : (k,) int64
        Landmarks whose ring search found no covered pixel.
    detector_figures : dict
        The detector's own JSON-able figures (:attr:`Detection.details`), e.g. the SDM's
        classifier score, spread and mirror agreement; empty for authored ids.
    kind : (68,) str
        Where each point comes from, for the review: ``"detected"``, ``"corrected"`` (moved
        by the eye/mouth correction or the lip-edge rule), ``"seeded"`` (a TD's seed vertex,
        an eye's points placed on its seed, or every point when the detector could not follow
        the seeds and the mean shape placed on them was used),
        ``"authored"`` (given ids); ``"unused"`` for authored -1.
    worn : (k,) int64
        Vertex ids of the pieces worn on the face (:func:`facedt_usd.worn.worn_pieces`: a
        lens, a rim), which the lift looked through; empty when there are none (or the face
        was found on a dense mesh's copy, where pieces are not told apart).
    """

    detected: np.ndarray
    refined: np.ndarray
    moved: np.ndarray
    vertex_ids: np.ndarray
    corrected: np.ndarray
    used: np.ndarray
    confidence: float
    view: str
    raster: Raster
    source: str
    view_rotation: np.ndarray
    vertex_pixels: np.ndarray
    views_tried: list = field(default_factory=list)
    correction: dict = field(default_factory=dict)
    moved_onto_skin: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    not_found: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    detector_figures: dict = field(default_factory=dict)
    kind: np.ndarray = field(default_factory=lambda: np.full(N_LANDMARKS, "detected", "<U9"))
    worn: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def _small_rotation(kind: str, degrees: float) -> np.ndarray:
    """Row-vector rotation: yaw about +Y, pitch about +X."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    if kind == "yaw":
        m = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    else:
        m = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return m.T


def candidate_views():
    """The axis views tried after +Z: list of (name, (3, 3) row-vector rotation)."""
    return [(name, rotation_to_canonical(np.array(up, float), np.array(front, float)))
            for name, front, up in _AXIS_VIEWS]


def _skin_triangles(mesh, normals=None, inside=None) -> np.ndarray:
    """(t,) bool: triangles of the connected piece with the largest area (``normals``: the
    unnormalized triangle normals of ``mesh.points``, if the caller has them; ``inside`` (t,)
    bool: count only these triangles' area, those in a window's view)."""
    if normals is None:
        normals = triangle_normals(mesh.points, mesh.triangles, normalize=False)
    area = np.linalg.norm(normals, axis=1)
    if inside is not None:
        area = np.where(inside, area, 0.0)
    comp = mesh.triangle_components
    return comp == int(np.argmax(np.bincount(comp, weights=area)))


def _in_window(points, triangles, raster) -> np.ndarray:
    """(t,) bool: triangles whose corners all lie in the raster's window (view points)."""
    (x0, y0), (x1, y1) = _raster_bounds(raster)
    xy = points[:, :2]
    ok = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    return ok[triangles].all(axis=1)


def _onto_skin(ids, points, skin_vertices, tolerance, local: bool = False):
    """(68,) ids with off-skin points moved to the nearest skin vertex within ``tolerance``.

    ids : (68,) int64 (-1 = none); points : (n, 3); skin_vertices : (n,) bool. ``local``: the
    search tree holds only the skin vertices within ``tolerance`` (a box) of the points moved
    (the same nearest vertex but for ties; a dense face's 500k-point tree costs 0.06 s).
    Returns (new ids, (68,) bool moved).
    """
    out = ids.copy()
    off = (ids >= 0) & ~skin_vertices[np.maximum(ids, 0)]
    moved = np.zeros(len(ids), dtype=bool)
    if not off.any():
        return out, moved
    if local:
        q = points[ids[off]]
        lo, hi = q.min(axis=0) - tolerance, q.max(axis=0) + tolerance
        skin_vertices = skin_vertices & ((points >= lo) & (points <= hi)).all(axis=1)
    sk = np.flatnonzero(skin_vertices)
    if len(sk) == 0:
        return out, moved
    d, j = cKDTree(points[sk]).query(points[ids[off]])
    near = d <= tolerance
    which = np.flatnonzero(off)[near]
    out[which] = sk[j[near]]
    moved[which] = True
    return out, moved


def _raster_bounds(raster):
    """Canonical window ((xmin, ymin), (xmax, ymax)) covered by a raster's pixels."""
    h, w = raster.face_id.shape
    corners = raster.unproject(np.array([[-0.5, h - 0.5], [w - 0.5, -0.5]]))
    return (tuple(corners[0]), tuple(corners[1]))


@dataclass
class _View:
    """One rendered and detected view of the search."""

    conf: float
    name: str
    rot: np.ndarray
    raster: Raster
    det: object  # Detection or None
    check: ViewCheck | None = None
    framed: bool = False  # a window of the view, not the whole mesh

    @property
    def valid(self) -> bool:
        return self.det is not None and (self.check is None or self.check.ok)


def _attempt(draw, detector, config, name, checker, tried, view, rot, bounds=None) -> _View:
    """Render one view (``bounds``: a canonical window of it, default the whole mesh), detect,
    check; the entry goes to ``tried``."""
    raster = draw(rot) if bounds is None else draw(rot, bounds)
    try:
        det = detector.detect(raster.image, raster.valid)
        conf = float(det.confidence)
    except LandmarkError as exc:
        det, conf = None, 0.0
        log.debug("%s: view %s: %s", name, view, exc)
    if det is not None and not np.isfinite(np.asarray(det.points, float)).all():
        det, conf = None, 0.0
    entry = {"view": view, "confidence": conf}
    chk = None
    if det is not None and conf >= config.min_confidence:
        chk = checker(raster, det, rot)
        if chk is not None and not chk.ok:
            entry["refused"] = chk.reason
            log.info("%s: view %s (confidence %.2f) refused: %s", name, view, conf, chk.reason)
    tried.append(entry)
    return _View(conf, view, rot, raster, det, chk, framed=bounds is not None)


def _better(cand: _View, cur) -> bool:
    return cand.valid and (cur is None or cand.conf > cur.conf)


def _head_windows(draw, detector, config, name, checker, tried, points, tris):
    """The best valid view through square windows at the top of a view, their sides
    ``config.head_windows`` x the drawn mesh's height in it, each centred across on the part
    of the mesh in its height (a whole character's head is the top of it): those of the front
    (+Z) view first, then, when none passes, those of each other axis view in turn (a character
    standing with its face to +X, or along Z in a Y-up shot) until one does. points (n, 3) and
    tris (d, 3): what the detection renders draw. Returns a _View or None."""
    if not len(config.head_windows) or not len(tris):
        return None
    if any("refused" in t for t in tried):
        # a view the detector was sure of failed the view check: the mesh shows the inside or
        # the back of a face, which no window of it cures
        return None
    best = None
    for view, rot, drawn in _window_views(points[np.unique(tris)], config):
        for f, square in _head_squares(drawn, config.head_windows):
            cand = _attempt(draw, detector, config, name, checker, tried,
                            f"{view} top {f:g}", rot, square)
            if cand.det is not None and not _inside_frame(cand.det.points, cand.raster):
                tried[-1]["refused"] = "the face it shows is cut by the window"
                continue
            best = cand if _better(cand, best) else best
        if best is not None and best.conf >= config.min_confidence:
            break
    return best


def _window_views(drawn, config) -> list:
    """[(name, (3, 3) rotation, the drawn points (n, 3) in that view)] of the views whose tops
    the head windows look at: the front (+Z), then every other axis view whose up is +Y or +Z
    (a character stands along +Y, or along +Z when a Z-up export is read as Y-up; one upside
    down is not looked for) in which the drawn points stand at least
    ``config.head_window_aspect`` as tall as wide (one lying across a view has no head at its
    top there)."""
    out = [("+Z", np.eye(3), drawn)]
    for view, rot in candidate_views()[1:]:
        up = np.asarray(rot)[:, 1]
        seen = drawn @ rot
        ext = np.ptp(seen, axis=0)
        if max(up[1], up[2]) > 0.5 and ext[1] >= config.head_window_aspect * ext[0]:
            out.append((view, rot, seen))
    return out


def _head_squares(points, fractions) -> list:
    """[(fraction, ((x0, y0), (x1, y1)))]: the squares at the top of the front view of
    ``points`` (n, 3) (canonical), sides ``fraction`` x their height, each centred across on
    the points in its height (a whole character's head is the top of it)."""
    top, height = float(points[:, 1].max()), float(np.ptp(points[:, 1]))
    out = []
    for f in fractions:
        side = f * height
        band = points[points[:, 1] >= top - side, 0]
        cx = 0.5 * (float(band.min()) + float(band.max()))
        hi = top + 0.05 * side
        out.append((f, ((cx - 0.55 * side, hi - 1.1 * side), (cx + 0.55 * side, hi))))
    return out


def _inside_frame(points, raster, margin: float = 0.02) -> bool:
    """The detected points (68, 2) all lie inside the image, ``margin`` of it from each edge
    (a face the window cuts is a part of a face, not a head seen whole)."""
    h, w = raster.face_id.shape
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    lo, hi = margin * np.array([w, h]), (1.0 - margin) * np.array([w, h])
    return bool(np.isfinite(p).all() and (p >= lo).all() and (p <= hi).all())


def _look_along(facing: np.ndarray, up: np.ndarray):
    """Row-vector rotation (3, 3) of the view looking straight at a surface facing ``facing``
    (3,) with ``up`` (3,) upright in the image (``points @ rot``: ``facing`` onto +Z, ``up``
    into the +Y half of the image plane), or None when ``up`` is along ``facing``."""
    z = np.asarray(facing, dtype=np.float64)
    z = z / max(float(np.linalg.norm(z)), 1e-12)
    u = np.asarray(up, dtype=np.float64)
    y = u - (u @ z) * z
    if np.linalg.norm(y) < 1e-6:
        return None
    y = y / np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def _facing_views(axis_views: list, facing: np.ndarray) -> list:
    """[(name, rotation)] looking straight at a surface that faces ``facing`` (3,): for each
    axis view (of ``axis_views``, the _Views tried) whose camera is nearest that direction
    (they differ in their up), the view along it with that view's up kept upright (a scan
    turned about the up axis and tilted is seen square on and unrolled)."""
    align = np.array([float((facing @ v.rot)[2]) for v in axis_views])
    out = []
    for v, a in zip(axis_views, align):
        rot = _look_along(facing, np.asarray(v.rot)[:, 1]) if a >= align.max() - 1e-6 else None
        if rot is not None:
            out.append((f"{v.name} facing", rot))
    return out


def _view_search(draw, detector, config, try_orientations: bool, name: str, checker,
                 facing=None):
    """Render and detect in +Z, then (if needed) in every candidate view.

    draw : rotation (3, 3)[, bounds] -> Raster; checker : (Raster, Detection, rot) -> ViewCheck
    or None (None: not checked). A view whose check fails never wins. ``facing``: (3,) the
    direction the drawn surface faces (:func:`facing.surface_facing`) or None: when no axis
    view passes, the view straight along it is tried and the small turns go round it. Returns
    (best valid _View or None, best _View by confidence, tried: list of {"view",
    "confidence"[, "refused"]}).
    """
    tried = []

    def attempt(view, rot):
        return _attempt(draw, detector, config, name, checker, tried, view, rot)

    better = _better

    first = attempt("+Z", np.eye(3))
    top = first
    best = first if first.valid else None
    if try_orientations or best is None or best.conf < config.min_confidence:
        axis_views = [first]
        for view, rot in candidate_views()[1:]:
            cand = attempt(view, rot)
            axis_views.append(cand)
            best = cand if better(cand, best) else best
            top = cand if cand.conf > top.conf else top
        if not try_orientations and best is not None and best.conf >= config.min_confidence:
            # an axis view that passes is kept, as the +Z view is: a face modelled along
            # another axis gets the landmarks it gets along +Z, not those of a turn around it
            # that scored a hair higher (a MakeHuman head facing +X in a Z-up asset took
            # "pitch-10" at 0.839 over its axis view's 0.825, and 32 other vertex ids)
            return best, top, tried
        bases = [best if best is not None else top]
        if facing is not None and (best is None or best.conf < config.min_confidence):
            # an open sheet (a scan taken from one side, a mask) that no axis view shows well
            # enough: look along the way it faces, and turn round that, not round the axis
            # view whose noise scored highest (a scan turned 25°: 0.01 from edge on). Each up
            # the axis views have along it is tried (which way is up is not known), and the
            # turns round each (_FACING_STEPS)
            bases = [attempt(view, rot) for view, rot in _facing_views(axis_views, facing)]
            steps = _FACING_STEPS
            for cand in bases:
                best = cand if better(cand, best) else best
                top = cand if cand.conf > top.conf else top
        else:
            steps = _STEPS
        for base in bases:
            for kind, deg in steps:
                cand = attempt(f"{base.name} {kind}{deg:+.0f}",
                               base.rot @ _small_rotation(kind, deg))
                best = cand if better(cand, best) else best
                top = cand if cand.conf > top.conf else top
    return best, top, tried


def _authored(mesh, pts, override_ids, draw, used_subset) -> LandmarkResult:
    """The result for authored vertex ids: no detection, no correction."""
    if isinstance(override_ids, LandmarkIds):
        ids = np.array(override_ids.ids, dtype=np.int64)
    else:
        ids = np.array(LandmarkIds.parse(override_ids, mesh.n_points, mesh.name,
                                         "overrides").ids)
    raster = draw(np.eye(3))
    ok = ids >= 0
    detected = np.full((N_LANDMARKS, 2), np.nan)
    detected[ok] = raster.project(pts[ids[ok]])
    refined = np.full((N_LANDMARKS, 2), -1, dtype=np.int64)
    refined[ok] = np.rint(detected[ok]).astype(np.int64)
    return LandmarkResult(
        detected=detected, refined=refined, moved=np.zeros(N_LANDMARKS, bool),
        vertex_ids=ids, corrected=np.zeros(N_LANDMARKS, bool), used=used_subset & ok,
        confidence=1.0, view="override", raster=raster, source="override",
        view_rotation=np.eye(3), vertex_pixels=detected.copy(),
        kind=np.where(ok, "authored", "unused").astype("<U9"))


def _worn_vertices(mesh, points, vmask, raster, pixels, index, config) -> np.ndarray:
    """(k,) int64 vertex ids of the pieces worn on the face (facedt_usd/worn.py) that cover
    it in ``raster`` (drawn within the box of the landmark ``pixels`` (68, 2): a lens, not a
    body below the head); empty: none. points (n, 3) the view's; vmask (T,) bool the skin's
    triangles; index (D,) the mesh triangle of each drawn row (None: every one, in order)."""
    none = np.zeros(0, np.int64)
    eye = eye_distance(pixels[36:42], pixels[42:48]) / raster.scale
    if not (config.worn_touch > 0 and config.worn_lying > 0) or not eye > 0:
        return none
    comp = mesh.components
    skin = np.zeros(int(comp.max()) + 1, dtype=bool)
    skin[np.unique(mesh.triangle_components[vmask])] = True
    # only a piece drawn over the face can be worn on it: that test is cheap, the contacts not
    px = pixels[np.isfinite(pixels).all(axis=1)]
    (x0, y0), (x1, y1) = np.floor(px.min(axis=0)).astype(int), np.ceil(px.max(axis=0)).astype(int)
    box = raster.face_id[max(y0, 0):max(y1 + 1, 0), max(x0, 0):max(x1 + 1, 0)]
    rows = np.unique(box[box >= 0])
    covering = np.zeros_like(skin)
    covering[mesh.triangle_components[rows if index is None else index[rows]]] = True
    if not (covering & ~skin).any():
        return none
    worn = covering & worn_pieces(points, mesh.triangles, comp, skin, config.worn_touch * eye,
                                  config.worn_lying * eye)
    if not worn.any():
        return none
    log.info("%s: %d pieces touch nothing of the face (worn: glasses?)", mesh.name,
             int(worn.sum()))
    return np.flatnonzero(worn[comp])


def _lift_drawing(view_pts, raster, tris, triangle_mask, worn, render_config):
    """(raster, rows, drawn index) the lift reads: the detection render's, or, with worn
    pieces drawn (``worn`` (k,) their vertex ids), a render of the same frame without them;
    ``rows`` (d,) the rows of ``tris`` drawn there (None: all), ``drawn index`` (d,) the mesh
    triangle of each (None = every triangle in order)."""
    index = None if triangle_mask is None else np.flatnonzero(triangle_mask)
    if not worn.size:
        return raster, None, index
    keep = ~np.isin(tris[:, 0], worn)
    if keep.all():
        return raster, None, index
    rows = np.flatnonzero(keep)
    lift = render(view_pts, tris[rows], resolution=render_config.resolution,
                  margin=render_config.margin, bounds=_raster_bounds(raster))
    return lift, rows, rows if index is None else index[rows]


def _skin_raster(view_pts, oriented, vmask, raster, drawn_index, render_config) -> Raster:
    """The skin alone in the detection render's frame: what the correction's visibility reads
    (depth and coverage; no shading).

    Where the detection render shows a skin triangle, that triangle is also the front-most of
    the skin (the skin is part of what was drawn), so only the pixels showing another piece
    (eyeballs, teeth, lashes) are rendered anew, with the skin triangles that can cover them:
    the same depths and coverage as a render of the whole skin, at a fraction of its cost.
    ``drawn_index`` (D,): the mesh triangle of each drawn row (None: every triangle, in order);
    a skin that was not all drawn is rendered whole.
    """
    drawn_skin = vmask if drawn_index is None else vmask[drawn_index]
    if drawn_index is not None and int(drawn_skin.sum()) != int(vmask.sum()):
        return render(view_pts, oriented[vmask], resolution=render_config.resolution,
                      margin=render_config.margin, bounds=_raster_bounds(raster), shade=False)
    fid = raster.face_id
    covered = fid >= 0
    other = np.zeros_like(covered)
    other[covered] = ~drawn_skin[fid[covered]]
    depth = np.where(covered & ~other, raster.depth, 0.0).astype(raster.depth.dtype)
    face = np.where(covered & ~other, 0, -1).astype(fid.dtype)
    if other.any():
        skin_tris = oriented[vmask]
        sel = window_triangles(triangle_boxes(raster.project(view_pts), skin_tris, fid.shape),
                               other)[0]
        behind = window_render(view_pts, skin_tris, raster, other, sel)
        hit = behind.face_id >= 0
        depth[hit] = behind.depth[hit]
        face[hit] = 0
    return Raster(face_id=face, bary=raster.bary, depth=depth, normal=raster.normal,
                  image=raster.image, scale=raster.scale, offset=raster.offset)


def _onto_mesh(mesh, view_pts, raster, tris, detected, config, render_config, vmask,
               oriented, eye_seeds=None, dense=None, drawn_index=None):
    """Detected pixels -> vertex ids: ring search, lift, eye/mouth correction, onto the skin.

    view_pts : (n, 3) points in the view; raster : its render of ``tris`` (t, 3); detected
    (68, 2); vmask : (T,) bool skin triangles of ``mesh.triangles``; oriented : (T, 3) those
    triangles with the winding of inward pieces reversed (:func:`facing.outward_triangles`).
    eye_seeds : {"eye_right" / "eye_left": (2,) seed pixel, "loose": names of eye seeds whose
    position snapped farther than ``landmarks.seed_eye_max_offset``}, optional
    (:func:`_recentre_eyes`).
    drawn_index : (D,) the mesh triangle of each drawn row, or None (every triangle, in
    order): which pixels of ``raster`` show the skin (:func:`_skin_raster`).
    dense : a :class:`dense.Drawing` when ``raster`` is its copy's render: the ring search,
    the lift and the lip-edge rule then read the full mesh rendered in windows round the
    detected points, the correction renders the skin and finds its loops in windows round
    the eyes and the mouth (:func:`_dense_lift`, docs/landmarks.md "Dense faces").
    Returns a dict of the
    :class:`LandmarkResult` fields it decides (refined, moved, vertex_ids, corrected,
    correction, moved_onto_skin, not_found) and ``recentred`` ((68,) bool, eye points placed on
    their seed).
    """
    if dense is None:
        refined, moved, found = ring_search(raster.face_id, detected, config.max_ring)
        edge = _lip_edge(raster, refined, found, detected, config)
        local = lift_to_vertices(raster, tris, refined)
    else:
        windows = _DenseWindows(mesh, view_pts, raster, detected, config, dense)
        refined, moved, found, edge, local = windows.lift(tris)
    reasons = {}
    if edge.any():
        moved = moved | edge
        reasons["lip_edge"] = (f"corrected ({', '.join(map(str, np.flatnonzero(edge)))} were past "
                               "the lip's occluding edge: moved onto its front side)")
    corrected = np.zeros(N_LANDMARKS, bool)
    ids = local
    if dense is not None and dense.skin_mask is vmask:  # the skin piece's vertices
        skin_v = mesh.components == dense.skin_piece
    else:
        skin_v = np.zeros(mesh.n_points, dtype=bool)
        skin_v[mesh.triangles[vmask].ravel()] = True
    if config.correct_eyes_mouth:
        near = None
        if dense is None:
            vis = vertex_visibility(_skin_raster(view_pts, oriented, vmask, raster,
                                                 drawn_index, render_config), view_pts)
        else:
            vis, near = windows.visibility(oriented, vmask, local)
        corr = correct_eyes_mouth(mesh, view_pts, local, visible=vis, detected=detected,
                                  to_image=raster.project, blend=config.correction_blend,
                                  fit_weight=config.correction_fit_weight, skin=skin_v,
                                  closed_min_facing=config.correction_closed_min_facing,
                                  near=near)
        ids, corrected = corr.vertex_ids, corr.corrected
        reasons = {**corr.reasons, **reasons}
    corrected = corrected | edge
    ids, recentred = _recentre_eyes(ids, view_pts, raster, skin_v, eye_seeds, config, reasons)
    lo, hi = bounds(view_pts if dense is not None and mesh.used_vertices.all()
                    else view_pts[mesh.used_vertices])
    size = float(np.linalg.norm(hi - lo))  # face size, view units
    ids, to_skin = _onto_skin(ids, view_pts, skin_v, config.skin_snap * size,
                              local=dense is not None)
    return dict(refined=refined, moved=moved, vertex_ids=ids, corrected=corrected,
                correction=reasons, moved_onto_skin=np.flatnonzero(to_skin),
                not_found=np.flatnonzero(~found), recentred=recentred)


_EYES = {"eye_right": tuple(range(36, 42)), "eye_left": tuple(range(42, 48))}


class _DenseWindows:
    """A dense face's full-resolution renders, in windows, in the frame of its copy's render.

    The ring search and the lift read the full mesh's drawn triangles rendered
    ``landmarks.detect_window`` pixels round each detected point (a point whose ring search
    reaches farther gets a window of ``max_ring``: the result is that of the whole render);
    the lip-edge rule reads the copy's render (its cliffs are the lip's), a point it moves
    is lifted from the full render at its new pixel (left where it was if that pixel is
    empty there). The correction's visibility renders the skin in the eyes' and the mouth's
    windows (their detected boxes grown by ``landmarks.correction_window`` widths).
    Which triangles can cover a window's pixels comes from their pixel boxes, found once.
    """

    def __init__(self, mesh, view_pts, raster, detected, config, dense):
        self.mesh, self.pts, self.raster, self.det = mesh, view_pts, raster, detected
        self.config, self.dense = config, dense
        self.boxes = view_boxes(mesh, view_pts, raster, dense.cols)
        self.need = lift_mask(raster.shape, detected, int(config.detect_window))
        self.outer = region_boxes(detected, config.correction_window, pad=8.0)
        self.vis_need = box_mask(raster.shape, self.outer)
        self.lift_sel, self.vis_sel = window_triangles(self.boxes, self.need, self.vis_need)

    def _rows(self, sel):
        """Mesh triangles -> rows of the drawn triangles (``Drawing.row_of``)."""
        if self.dense.row_of is None:
            return sel
        r = self.dense.row_of[sel]
        return r[r >= 0]

    def _render(self, tris, need, sel=None):
        sel = window_triangles(self.boxes, need)[0] if sel is None else sel
        return window_render(self.pts, tris, self.raster, need, self._rows(sel))

    def lift(self, tris):
        """(refined, moved, found, lip edge (68,) bool, lifted ids (68,)) on ``tris``."""
        config, det = self.config, self.det
        lifted = self._render(tris, self.need, self.lift_sel)
        refined, moved, found = ring_search(lifted.face_id, det, config.max_ring)
        ok = np.isfinite(det).all(axis=1)
        ring = np.abs(refined - np.rint(np.where(ok[:, None], det, 0))).max(axis=1)
        far = ok & (~found | (ring > int(config.detect_window)))
        if far.any():
            self.need = self.need | lift_mask(self.raster.shape,
                                              np.where(far[:, None], det, np.nan),
                                              int(config.max_ring))
            lifted = self._render(tris, self.need)
            refined, moved, found = ring_search(lifted.face_id, det, config.max_ring)
        before = refined.copy()
        edge = _lip_edge(self.raster, refined, found, det, config)
        if edge.any():
            c, r = refined[edge, 0], refined[edge, 1]
            if not self.need[r, c].all():
                self.need = self.need.copy()
                self.need[r, c] = True
                lifted = self._render(tris, self.need)
            empty = np.flatnonzero(edge)[lifted.face_id[r, c] < 0]
            refined[empty] = before[empty]
            edge[empty] = False
        return refined, moved, found, edge, lift_to_vertices(lifted, tris, refined)

    def visibility(self, oriented, vmask, local):
        """((n,) bool skin-visible vertices, (n,) bool ``near``: where loops are looked for).

        Both are judged only for vertices in the eye / mouth windows, on a piece holding one
        of the lifted eye or mouth points ``local`` (a loop is taken only on such a piece),
        and no deeper than the window's width behind the skin it shows (the back of the head
        projects into the windows too).
        """
        mesh, pts, raster = self.mesh, self.pts, self.raster
        vr = window_render(pts, oriented, raster, self.vis_need, self.vis_sel, subset=vmask)
        pieces = np.zeros(int(mesh.components.max()) + 1, dtype=bool)
        pieces[mesh.components[local[36:68][local[36:68] >= 0]]] = True
        on = pieces[mesh.components]
        pix = raster.project(pts)
        inner = region_boxes(self.det, self.config.correction_window)
        cand = np.zeros(len(pts), dtype=bool)
        near = np.zeros(len(pts), dtype=bool)
        for box, big in zip(inner, self.outer):
            win = box_mask(raster.shape, [big]) & vr.valid
            if not win.any():
                continue
            floor = float(vr.depth[win].min()) - (big[2] - big[0]) / raster.scale
            deep = on & (pts[:, 2] >= floor)
            cand |= deep & in_boxes(pix, [big])
            near |= deep & in_boxes(pix, [box])
        vis = np.zeros(len(pts), dtype=bool)
        idx = np.flatnonzero(cand)
        vis[idx] = vertex_visibility(vr, pts[idx])
        return vis, near


def _recentre_eyes(ids, view_pts, raster, skin_v, eye_seeds, config, reasons):
    """Seeded eyes whose points ended away from their seed, placed back on it.

    An eye seed is the TD's word on where the eye's centre is. When the centroid of the eye's
    six points (their vertices, projected; after the correction) lies more than
    ``landmarks.seed_eye_max_offset`` x the seeds' eye distance from the seed pixel (and the
    seed is a vertex, or a position within that offset of its vertex: ``Seeds.snap``), the six
    points keep their shape and depth and are moved by that offset in the image plane, each
    onto the nearest skin vertex (a re-lift from the render would land on a stuck-on eyeball's
    front). ids : (68,) int64 (a copy is returned); skin_v : (n,) bool skin vertices;
    eye_seeds : as for :func:`_onto_mesh`; reasons : the correction dict, given a line per eye
    moved. Returns (ids, (68,) bool moved).
    """
    ids = np.array(ids, dtype=np.int64, copy=True)
    moved = np.zeros(N_LANDMARKS, bool)
    skin_ids = np.flatnonzero(skin_v)
    if not len(skin_ids):
        return ids, moved
    if not eye_seeds or "eye_right" not in eye_seeds or "eye_left" not in eye_seeds \
            or not config.seed_eye_max_offset > 0:
        return ids, moved
    scale = float(np.linalg.norm(np.subtract(eye_seeds["eye_left"], eye_seeds["eye_right"])))
    if not scale > 0:
        return ids, moved
    for name, members in _EYES.items():
        m = np.array(members)
        if (ids[m] < 0).any() or name in eye_seeds.get("loose", ()):
            continue
        pix = raster.project(view_pts[ids[m]])
        off = np.asarray(eye_seeds[name], dtype=np.float64) - pix.mean(axis=0)
        err = float(np.linalg.norm(off)) / scale
        if not err > config.seed_eye_max_offset:
            continue
        shift = np.array([off[0], -off[1], 0.0]) / raster.scale  # pixel y runs down
        _, near = cKDTree(view_pts[skin_ids]).query(view_pts[ids[m]] + shift)
        ids[m] = skin_ids[near]
        moved[m] = True
        reasons[f"{name}_seed"] = (f"corrected (its points were {err:.2f} x the seeds' eye "
                                   "distance from its seed: placed on the seed)")
        log.info("%s points %.2f x the seeds' eye distance from the seed: placed on it", name,
                 err)
    return ids, moved


_OUTER_LIP = (49, 50, 51, 52, 53, 55, 56, 57, 58, 59)


def _lip_edge(raster, refined, found, detected, config) -> np.ndarray:
    """(68,) bool: outer-lip points (49-53, 55-59) outside the inner lip, moved in place in
    ``refined`` (k, 2) onto the front side of an occluding edge (:func:`refine.occluding_edge_snap`;
    ``landmarks.lip_edge_radius`` and ``lip_edge_depth`` in outer-eye distances, 0 = off)."""
    eye_px = float(np.linalg.norm(detected[36] - detected[45]))
    inner = detected[60:68]
    mouth = detected[48:68]
    if not (eye_px > 0 and np.isfinite(mouth).all()) or config.lip_edge_radius <= 0:
        return np.zeros(N_LANDMARKS, bool)
    # not the corners (where the lips meet, the opening shows what lies behind), nor points
    # inside the inner lip's polygon (the mouth's opening, not an overhang)
    poly = inner.astype(np.float32).reshape(-1, 1, 2)
    members = [k for k in _OUTER_LIP if found[k] and cv2.pointPolygonTest(
        poly, (float(refined[k, 0]), float(refined[k, 1])), False) < 0]
    if not members:
        return np.zeros(N_LANDMARKS, bool)
    new, edge = occluding_edge_snap(raster.depth, raster.valid, refined, members,
                                    mouth.mean(axis=0), config.lip_edge_radius * eye_px,
                                    config.lip_edge_depth * eye_px / raster.scale)
    refined[:] = new
    if edge.any():
        log.info("outer-lip points %s were past the lip's occluding edge: moved onto its front "
                 "side", np.flatnonzero(edge).tolist())
    return edge


def _seeded_view(draw, detector, seeds: Seeds, pts, config, name, checker, frame=True):
    """The view and detection the seeds ask for (module docstring of :mod:`seeds`).

    Returns (_View, tried). Raises LandmarkError when the detection does not follow the seeds
    or the view check refuses the seeded view. ``frame`` False: never framed on the seeds (a
    dense face's detection copy is decimated for the whole frame).
    """
    pos = seeds.positions(pts)
    rot = seed_view(pos)
    view = "seeds" if rot is not None else "+Z seeded"
    rot = np.eye(3) if rot is None else rot
    raster = draw(rot)
    bounds = _seed_window(pos, rot, raster, config) if frame else None
    if bounds is not None:  # a face small in the frame (a whole character): framed on it
        raster = draw(rot, bounds)
        view += " framed"
    s2d = {k: raster.project(v @ rot)[0] for k, v in pos.items()}
    check_seeds = ("check the seeds (eye_right is the subject's right eye, on the left seen from "
                   "the front; mouth_right likewise) and the mesh's normals, or author "
                   "primvars:facedt:landmarks")
    try:
        if hasattr(detector, "detect_seeded"):
            det = detector.detect_seeded(raster.image, raster.valid, s2d, config.seed_tolerance)
        else:
            det = detector.detect(raster.image, raster.valid)
    except LandmarkError as exc:
        raise LandmarkError(f"no face in the view the seeds ask for ({exc}); " + check_seeds,
                            prim=name) from exc
    err = seed_error(np.asarray(det.points, dtype=np.float64), s2d)
    tried = [{"view": view, "confidence": float(det.confidence)}]
    if not err <= config.seed_tolerance:
        raise LandmarkError(
            f"the detector's face does not follow the seeds ({err:.2f} x their scale apart, "
            f"more than landmarks.seed_tolerance {config.seed_tolerance}); give all five "
            "seeds, or " + check_seeds, prim=name)
    chk = checker(raster, det, rot)
    if chk is not None and not chk.ok:
        tried[0]["refused"] = chk.reason
        raise LandmarkError(
            f"the view the seeds ask for is not the outside of a face: {chk.reason}; "
            + check_seeds, prim=name)
    return _View(float(det.confidence), view, rot, raster, det, chk,
                 framed=bounds is not None), tried


def _found_view(draw, detector, config, try_orientations, name, checker, points, tris,
                windows: bool = True):
    """(the view the landmarks come from, tried) without seeds: the view search, then the
    head windows for a mesh refused in every view, then the face framed when it is small in
    the frame (``windows`` False: neither, for a dense face whose detection copy is decimated
    for the whole frame). Raises LandmarkError (:func:`_refuse`) when no view passes."""
    facing = surface_facing(points, tris, config.facing_min)
    best, top, tried = _view_search(draw, detector, config, try_orientations, name, checker,
                                    facing)
    if not windows:
        if best is None or best.conf < config.min_confidence:
            _refuse(name, best, top, tried, config)
        return best, tried
    if best is None or best.conf < config.min_confidence:
        win = _head_windows(draw, detector, config, name, checker, tried, points, tris)
        if win is not None and win.conf >= config.min_confidence:
            log.info("%s: no face in the whole views; found in the window %s", name, win.name)
            best = win
        elif win is not None and win.conf > top.conf:
            top = win
    if best is None or best.conf < config.min_confidence:
        _refuse(name, best, top, tried, config)
    return _framed_on_face(best, draw, detector, config, name, checker, tried), tried


def _framed_on_face(best: _View, draw, detector, config, name, checker, tried) -> _View:
    """The view kept, detected again through a window framed on its face when that face is
    small in the frame (its eye centres less than ``config.frame_below`` of the image apart: a
    bust, a whole character): a square of ``config.face_window`` eye distances round the
    detected points. The framed view is kept if it passes ``min_confidence`` and the view
    check; else the first."""
    pts = np.asarray(best.det.points, dtype=np.float64).reshape(N_LANDMARKS, 2)
    if not np.isfinite(pts).all():
        return best
    eyes = [pts[list(m)].mean(axis=0) for m in _EYES.values()]
    eye = float(np.linalg.norm(eyes[1] - eyes[0]))  # pixels
    bounds = _face_square(best.raster.unproject(pts.mean(axis=0)[None])[0], eye,
                          best.raster.face_id.shape[1], config, float(best.raster.scale))
    if bounds is None:
        return best
    cand = _attempt(draw, detector, config, name, checker, tried, f"{best.name} framed",
                    best.rot, bounds)
    if cand.valid and cand.conf >= config.min_confidence:
        log.info("%s: face %.0f px across its eyes in view %s: detected again framed on it "
                 "(confidence %.3f)", name, eye, best.name, cand.conf)
        return cand
    return best


def _seed_window(pos: dict, rot, raster, config):
    """The canonical window ((xmin, ymin), (xmax, ymax)) a seeded view is framed on, or None:
    when the seeds' eyes lie less than ``config.frame_below`` of the image apart, a square of
    ``config.face_window`` x their distance centred on the seeds (without both eye seeds, the
    seeds' largest distance stands for it)."""
    if len(pos) < 2:
        return None
    xy = {k: (np.asarray(v, dtype=np.float64) @ rot)[:2] for k, v in pos.items()}
    if "eye_right" in xy and "eye_left" in xy:
        eye = float(np.linalg.norm(xy["eye_left"] - xy["eye_right"]))
    else:
        q = np.array(list(xy.values()))
        eye = float(np.max(np.linalg.norm(q[:, None] - q[None], axis=2)))
    width = raster.face_id.shape[1] / float(raster.scale)  # the frame's side, canonical units
    return _face_square(np.mean(list(xy.values()), axis=0), eye, width, config)


def _face_square(centre, eye: float, width: float, config, scale: float = 1.0):
    """The canonical window ((xmin, ymin), (xmax, ymax)) a face small in its frame is framed
    on, or None: when its eyes lie ``eye`` apart, less than ``config.frame_below`` x the
    frame's ``width`` (both in one unit, ``scale`` of them per canonical unit), a square of
    ``config.face_window`` eye distances round ``centre`` (canonical (2,))."""
    if not config.frame_below > 0 or not 0 < eye < config.frame_below * width:
        return None
    half = 0.5 * config.face_window * eye / scale
    return ((centre[0] - half, centre[1] - half), (centre[0] + half, centre[1] + half))


def _drawn_triangles(mesh, pts, triangle_mask, config, normals):
    """(tris (d, 3) drawn, oriented (T, 3) all, inward (d,) bool) for the detection renders.

    Pieces wound inwards are reversed (drawn from outside, facing.py) unless
    ``config.redraw_inward`` is off; ``inward`` marks drawn triangles whose piece, as drawn,
    is wound inwards (none once they are redrawn). ``triangle_mask`` (T,) bool selects the
    drawn triangles (default all). ``normals`` (T, 3): unnormalized triangle normals of
    ``pts``.
    """
    name = mesh.name
    tri_index = np.arange(len(mesh.triangles))
    if triangle_mask is not None:
        tm = np.asarray(triangle_mask, dtype=bool)
        if tm.shape != (len(mesh.triangles),):
            raise MeshError(f"triangle_mask must be ({len(mesh.triangles)},) bool", prim=name)
        tri_index = np.flatnonzero(tm)
    # draw the outside of every piece whose winding is known to point inwards (facing.py)
    oriented, flipped, scores = outward_triangles(
        pts, mesh.triangles, mesh.triangle_components,
        config.inward_orientation if config.redraw_inward else np.inf, normals)
    # drawn triangles whose piece, as drawn, is wound inwards (none once they are redrawn)
    piece_score = scores[mesh.triangle_components] * np.where(flipped, -1.0, 1.0)
    inward = (piece_score < -config.inward_orientation)[tri_index]
    if flipped.any():
        log.info("%s: %d triangles on pieces wound inwards are drawn reversed (their outside)",
                 name, int(flipped.sum()))
    return oriented[tri_index], oriented, inward



def _checker(pts, tris, inward, config):
    """``check(raster, detection, rot) -> ViewCheck or None`` (None: ``config.check_views`` off).

    pts, tris, inward: what the detection renders draw (a dense face's copy: dense.py).
    """

    def check(raster, det, rot):
        if not config.check_views:
            return None
        d = np.asarray(det.points, dtype=np.float64).reshape(N_LANDMARKS, 2)
        refined, _, found = ring_search(raster.face_id, d, config.max_ring)
        ids = lift_to_vertices(raster, tris, refined)
        lifted = np.full((N_LANDMARKS, 3), np.nan)
        lifted[ids >= 0] = pts[ids[ids >= 0]] @ rot
        return check_view(raster, d, refined, found, lifted, inward,
                          min_coverage=config.view_min_coverage,
                          min_bulge=config.view_min_bulge,
                          min_handedness=config.view_min_handedness)

    return check


def _review(view: _View, tried) -> dict:
    """The view shown by the failure image (facedt_usd.review.write_failure_review)."""
    return {"raster": view.raster, "confidence": view.conf, "view": view.name,
            "views_tried": tried,
            "points": None if view.det is None else np.asarray(view.det.points, float)}


def _refuse(name, best, top, tried, config):
    """Raise the LandmarkError of a search that found no valid view above the threshold.

    The error carries ``review`` (:func:`_review` of the best-scoring view) for the failure
    image.
    """
    todo = ("look at the review image; if the mesh is a face, give up to five seed points (eye "
            "centres, nose tip, mouth corners) or author primvars:facedt:landmarks (68 vertex "
            "ids, -1 = unused) on the mesh or in a landmarks JSON")
    if top.check is not None and not top.check.ok:
        err = LandmarkError(
            f"no view shows the outside of a face: the best-scoring view {top.name} (confidence "
            f"{top.conf:.2f}) was refused because {top.check.reason}; check the mesh's normals "
            "(winding) and its front and up axes, then " + todo, prim=name)
    else:
        conf = 0.0 if best is None else best.conf
        view = top.name if best is None else best.name
        err = LandmarkError(
            f"landmark confidence {max(conf, top.conf if top.check is None else 0.0):.2f} is "
            f"below landmarks.min_confidence {config.min_confidence:.2f} (best of {len(tried)} "
            f"view(s), {view}); " + todo, prim=name)
    err.review = _review(top, tried)
    raise err


def _drawing(mesh, pts, triangle_mask, config, render_config):
    """What the detection renders draw: (dense :class:`dense.Drawing` or None, normals (T, 3)
    unnormalized or None, tris (D, 3) the mesh's drawn triangles, oriented (T, 3), the drawn
    points and triangles, inward (d,) bool per drawn triangle)."""
    if 0 < config.detect_max_triangles < len(mesh.triangles):
        # detection on a decimated copy, the lift on the full mesh in windows (dense.py)
        d = drawing(mesh, pts, triangle_mask, config, render_config)
        return d, None, d.full_tris, d.oriented, d.points, d.tris, d.inward
    # unnormalized triangle normals, shared by the piece orientation and the skin's area
    normals = triangle_normals(pts, mesh.triangles, normalize=False)
    tris, oriented, inward = _drawn_triangles(mesh, pts, triangle_mask, config, normals)
    return None, normals, tris, oriented, pts, tris, inward


def _eye_seed_pixels(seeds: Seeds, pts, raster, rot, config) -> dict:
    """The eye seeds' pixels in the view (:func:`_onto_mesh`'s ``eye_seeds``)."""
    pos = seeds.positions(pts)
    eye_seeds = {k: raster.project(pos[k] @ rot)[0] for k in _EYES if k in pos}
    # an eye seed given as a position its vertex is far from said only "about here"
    eye_seeds["loose"] = {k for k in _EYES if seeds.snap.get(k, 0.0) > config.seed_eye_max_offset}
    return eye_seeds


def _seeded_kinds(seeds: Seeds, det, ids, kind, recentred) -> None:
    """The seeds' own vertices into ``ids`` (68,), and the points they placed marked
    ``"seeded"`` in ``kind`` (68,), in place."""
    if det.details.get("seed_fallback"):
        kind[:] = "seeded"
    kind[recentred] = "seeded"
    for sname, v in seeds.ids.items():
        if SEED_LANDMARK[sname] is not None:
            ids[SEED_LANDMARK[sname]] = v
            kind[SEED_LANDMARK[sname]] = "seeded"


def _check_found(name, used, used_subset, config, review) -> None:
    """Raise the LandmarkError of too few of the subset's landmarks on the mesh (carrying
    ``review`` for the failure image); log those not found."""
    n_sub = int(used_subset.sum())
    if used.sum() < config.min_found_fraction * n_sub:
        err = LandmarkError(
            f"only {int(used.sum())} of the {n_sub} landmarks used landed on the mesh in view "
            f"{review['view']}; look at the review image, then author primvars:facedt:landmarks "
            "or pass a landmarks JSON", prim=name)
        err.review = review
        raise err
    if (used_subset & ~used).any():
        log.warning("%s: landmarks %s found no covered pixel within %d rings and are not used",
                    name, np.flatnonzero(used_subset & ~used).tolist(), config.max_ring)


def locate_landmarks(mesh, canonical_points, detector, config, render_config,
                     override_ids=None, try_orientations: bool = False,
                     triangle_mask=None, visibility_mask=None,
                     seeds: Seeds | None = None) -> LandmarkResult:
    """Landmarks of one face.

    Parameters
    ----------
    mesh : FaceMesh
    canonical_points : (n, 3) float
        The mesh's points in the canonical frame.
    detector : Detector
        ``detect(image (H, W) uint8, valid (H, W) bool) -> Detection``.
    config : LandmarkConfig
    render_config : RenderConfig
    override_ids : LandmarkIds or (68,) int, optional
        Authored vertex ids (-1 = unused): detection and correction are skipped.
    try_orientations : bool
        Try every candidate view even if the +Z view scores well enough.
    triangle_mask : (t,) bool, optional
        Triangles of ``mesh.triangles`` to draw (default all): leave out transparent shells.
    visibility_mask : (t,) bool, optional
        Triangles that decide which vertices are visible for the eye/mouth correction (default:
        the largest-area connected piece, i.e. the skin, so eyelashes, tear and occlusion
        shells in front of the eyes never hide the lid margin).
    seeds : Seeds, optional
        Up to five TD-given points (:meth:`Seeds.parse`): they pick the view and start the
        detector; the view search and ``config.min_confidence`` are skipped (the seeds vouch
        for the face), the view check is not.

    A dense mesh (above ``config.detect_max_triangles``) that no view of its decimated copy
    shows is tried again cropped to the top of its front view (:func:`_dense_head_crops`:
    a whole character in one dense mesh, whose head the copy draws a few cells across).

    Raises
    ------
    LandmarkError
        Best view below ``config.min_confidence``, fewer than ``config.min_found_fraction`` of
        the subset's landmarks on the mesh.
    LandmarkIdsError
        Malformed ``override_ids`` (:meth:`LandmarkIds.parse`).
    """
    big = override_ids is None and 0 < config.detect_max_triangles < len(mesh.triangles)
    if big and seeds is not None:
        crop = _seed_crop(mesh, canonical_points, seeds, config, triangle_mask)
        if crop is not None:  # a small face of a dense mesh: found on a mesh of its own
            return _on_crop(crop, canonical_points, detector, config, render_config,
                            try_orientations, visibility_mask, " (round the seeds)")
    dense = big and seeds is None and len(config.head_windows) > 0
    try:
        return _locate(mesh, canonical_points, detector, config, render_config, override_ids,
                       try_orientations, triangle_mask, visibility_mask, seeds)
    except LandmarkError as err:
        tried = (getattr(err, "review", None) or {}).get("views_tried") or []
        if not dense or any("refused" in t for t in tried):
            raise  # a face seen from behind or inside: no crop of it cures that
        found = _dense_head_crops(mesh, canonical_points, detector, config, render_config,
                                  try_orientations, triangle_mask, visibility_mask)
        if found is None:
            raise
        return found


def _dense_head_crops(mesh, canonical_points, detector, config, render_config,
                      try_orientations, triangle_mask, visibility_mask):
    """The landmarks of a dense mesh found on a crop of it, or None.

    Crops: the triangles whose corners all lie in a square at the top of the front (+Z) view,
    sides ``config.head_windows`` x the drawn mesh's height (each centred across on the part
    of the mesh in its height, as :func:`_head_windows` frames them), at every depth; when none
    is found, those at the top of each other axis view of :func:`_window_views` in turn. Each crop
    is a mesh of its own: its detection copy is decimated for the crop, and its own view search
    frames it. The crop found with the highest confidence gives the result (as the windows of
    :func:`_head_windows` compete), its vertex and face ids turned back into the mesh's.
    mesh, canonical_points (n, 3), the rest as for :func:`locate_landmarks`.
    """
    pts = np.asarray(canonical_points, dtype=np.float64)
    drawn = _drawn_mask(mesh, triangle_mask)
    inner = replace(config, head_windows=())
    best = None
    for view, rot, on in _window_views(pts[np.unique(mesh.triangles[drawn])], config):
        corners = (pts @ rot)[mesh.triangles][..., :2]
        where = "" if view == "+Z" else f" of view {view}"
        for f, (lo, hi) in _head_squares(on, config.head_windows):
            inside = ((corners >= lo) & (corners <= hi)).all(axis=(1, 2))
            crop = _crop(mesh, inside & drawn, drawn)
            if crop is None:
                continue
            log.info("%s: no view of the decimated copy shows a face; trying the top %g%s of "
                     "it (%d of %d triangles)", mesh.name, f, where, len(crop[2]),
                     len(mesh.triangles))
            try:
                res = _on_crop(crop + (drawn, None), pts, detector, inner, render_config,
                               try_orientations, visibility_mask,
                               f" (top {f:g}{where} of the mesh)")
            except LandmarkError:
                continue
            if best is None or res.confidence > best.confidence:
                best = res
        if best is not None:
            break
    return best


def _drawn_mask(mesh, triangle_mask) -> np.ndarray:
    """(T,) bool: the drawn triangles (``triangle_mask``, None = all)."""
    return np.ones(len(mesh.triangles), dtype=bool) if triangle_mask is None else \
        np.asarray(triangle_mask, dtype=bool)


def _on_crop(crop, canonical_points, detector, config, render_config, try_orientations,
             visibility_mask, tag: str) -> LandmarkResult:
    """:func:`_locate` on ``crop`` ((mesh, used, sel, drawn, seeds or None): :func:`_crop` and
    the mesh's drawn triangles) and the result in the mesh's numbering
    (:func:`_uncropped`, ``tag`` added to its views)."""
    sub, used, sel, drawn, seeds = crop
    res = _locate(sub, np.asarray(canonical_points, dtype=np.float64)[used], detector, config,
                  render_config, None, try_orientations, None,
                  None if visibility_mask is None else
                  np.asarray(visibility_mask, dtype=bool)[sel], seeds)
    return _uncropped(res, used, sel, drawn, tag)


def _crop(mesh, keep, drawn, extra=()):
    """(crop FaceMesh, used (k,) its vertices' mesh ids, sel (c,) its triangles' mesh rows) of
    the triangles ``keep`` (T,) bool and the vertices ``extra`` (seeds: a vertex no triangle
    uses, in an eye hole, is a valid seed), or None: fewer than 100 triangles, or every one of
    the ``drawn`` (T,) bool."""
    from facedt_usd.mesh import FaceMesh

    sel = np.flatnonzero(keep)
    if len(sel) < 100 or len(sel) == int(np.count_nonzero(drawn)):
        return None
    corners = mesh.triangles[sel]
    used = np.union1d(corners.ravel(), np.asarray(extra, dtype=np.int64))
    tris = np.searchsorted(used, corners)
    return FaceMesh.from_triangles(mesh.points[used], tris, name=mesh.name), used, sel


def _seed_crop(mesh, canonical_points, seeds: Seeds, config, triangle_mask):
    """A dense mesh's crop round its seeds when they mark a face small in it (their eyes less
    than ``config.frame_below`` x the mesh's width apart): the triangles whose corners all lie
    in a square of ``config.face_window`` eye distances centred on the seeds (front view, every
    depth). Returns (crop, used, sel, drawn, the seeds in the crop's numbering) or None (no
    two eye seeds, a face not small, a seed outside the square)."""
    pts = np.asarray(canonical_points, dtype=np.float64)
    pos = seeds.positions(pts)
    if not {"eye_right", "eye_left"} <= set(pos) or not config.frame_below > 0:
        return None
    drawn = _drawn_mask(mesh, triangle_mask)
    q = pts[np.unique(mesh.triangles[drawn])]
    eye = float(np.linalg.norm((pos["eye_right"] - pos["eye_left"])[:2]))
    if not 0 < eye < config.frame_below * float(np.ptp(q[:, :2], axis=0).max()):
        return None
    centre = np.mean(list(pos.values()), axis=0)[:2]
    half = 0.5 * config.face_window * eye
    ids = np.array([int(v) for v in seeds.ids.values()], dtype=np.int64)
    if not (np.abs(pts[ids, :2] - centre) <= half).all():
        return None
    inside = (np.abs(pts[mesh.triangles][..., :2] - centre) <= half).all(axis=(1, 2))
    got = _crop(mesh, inside & drawn, drawn, ids)
    if got is None:
        return None
    crop, used, sel = got
    log.info("%s: the seeds mark a face small in a dense mesh; it is found on the %d "
             "triangles round them", mesh.name, len(sel))
    renumbered = dict(zip(seeds.ids, np.searchsorted(used, ids).tolist()))  # used is sorted
    return crop, used, sel, drawn, replace(seeds, ids=renumbered)


def _uncropped(res: LandmarkResult, used, sel, drawn, tag: str) -> LandmarkResult:
    """A crop's :class:`LandmarkResult` in the mesh's numbering: ``used`` (k,) the mesh
    vertex of each crop vertex, ``sel`` (c,) the mesh triangle of each crop triangle,
    ``drawn`` (T,) bool the mesh's drawn triangles (what the raster's face ids index); ``tag``
    is added to the view names."""
    ids = np.where(res.vertex_ids >= 0, used[np.maximum(res.vertex_ids, 0)], -1)
    row_of = np.cumsum(drawn) - 1  # mesh triangle -> its row among the drawn ones
    fid = res.raster.face_id
    face = np.where(fid >= 0, row_of[sel[np.maximum(fid, 0)]], -1).astype(np.int32)
    return replace(res, vertex_ids=ids.astype(np.int64), raster=replace(res.raster, face_id=face),
                   worn=used[res.worn],
                   view=res.view + tag,
                   views_tried=[dict(t, view=t["view"] + tag) for t in res.views_tried])


def _locate(mesh, canonical_points, detector, config, render_config, override_ids,
            try_orientations, triangle_mask, visibility_mask, seeds) -> LandmarkResult:
    """:func:`locate_landmarks` on the mesh as it is."""
    name = mesh.name
    pts = np.asarray(canonical_points, dtype=np.float64)
    if pts.shape != (mesh.n_points, 3) or not np.isfinite(pts).all():
        raise MeshError(f"canonical points must be finite ({mesh.n_points}, 3), got "
                        f"{pts.shape}", prim=name)
    if triangle_mask is not None and np.shape(triangle_mask) != (len(mesh.triangles),):
        raise MeshError(f"triangle_mask must be ({len(mesh.triangles)},) bool", prim=name)
    dense, normals, tris, oriented, draw_pts, draw_tris, inward = _drawing(
        mesh, pts, triangle_mask, config, render_config)
    rotated = {}  # the points in the last view drawn (a 500k-point product costs ~0.1 s)

    def in_view(rot, points=draw_pts):
        key = (id(points), np.asarray(rot, dtype=np.float64).tobytes())
        if key not in rotated:
            rotated.clear()
            rotated[key] = points @ rot
        return rotated[key]

    def draw(rot, bounds=None):
        # a dense face's copy is framed as the mesh would be, in the axis views; a window
        # (bounds) frames itself
        frame = None if dense is None or bounds is not None else view_frame(
            dense, rot, render_config.resolution, render_config.margin)
        return render(in_view(rot), draw_tris, resolution=render_config.resolution,
                      margin=render_config.margin, frame=frame, bounds=bounds)

    used_subset = subset_mask(config.subset)
    if override_ids is not None:
        if dense is not None:
            return _authored(mesh, pts, override_ids,
                             lambda rot: copy_raster(draw(rot), dense.origin), used_subset)
        res = _authored(mesh, pts, override_ids, draw, used_subset)
        return replace(res, worn=_worn_vertices(
            mesh, pts, _skin_triangles(mesh), res.raster, res.detected,
            None if triangle_mask is None else np.flatnonzero(triangle_mask), config))

    checker = _checker(draw_pts, draw_tris, inward, config)
    if seeds is not None:
        best, tried = _seeded_view(draw, detector, seeds, pts, config, name, checker,
                                   frame=dense is None)
    else:
        best, tried = _found_view(draw, detector, config, try_orientations, name, checker,
                                  draw_pts, draw_tris, windows=dense is None)
    conf, view, rot, raster, det = best.conf, best.name, best.rot, best.raster, best.det
    log.info("%s: landmarks from view %s, confidence %.3f", name, view, conf)

    detected = np.asarray(det.points, dtype=np.float64).reshape(N_LANDMARKS, 2)
    if dense is not None and np.array_equal(rot, np.eye(3)):
        view_pts = pts  # pts @ I but for the sign of zeros: 10-20 ms on 500k points
    else:
        view_pts = in_view(rot, pts)
    rotated.clear()
    if visibility_mask is not None:
        vmask = np.asarray(visibility_mask, dtype=bool)
    elif dense is not None:
        vmask = dense.skin_mask
    else:
        same = pts is mesh.points or np.array_equal(pts, mesh.points)
        # through a window, the skin is the largest piece of what the window shows (a whole
        # character's head may be a piece of its own beside a larger body)
        vmask = _skin_triangles(mesh, normals if same else None,
                                _in_window(view_pts, mesh.triangles, raster)
                                if best.framed else None)
    eye_seeds = None if seeds is None else _eye_seed_pixels(seeds, pts, raster, rot, config)
    worn = np.zeros(0, np.int64) if dense is not None else _worn_vertices(
        mesh, view_pts, vmask, raster, detected,
        None if triangle_mask is None else np.flatnonzero(triangle_mask), config)
    lift_raster, rows, lift_index = _lift_drawing(view_pts, raster, tris, triangle_mask, worn,
                                                  render_config)
    lift_tris = tris if rows is None else tris[rows]
    if rows is not None and seeds is None:
        again = _attempt(lambda _rot: lift_raster, detector, config, name,
                         _checker(draw_pts, lift_tris, inward[rows], config), tried,
                         view + " (worn pieces left out)", rot)
        if again.valid and again.conf >= config.min_confidence and again.conf > conf:
            # the face without its glasses: what the detector was trained on
            conf, view, raster, det = again.conf, again.name, lift_raster, again.det
            detected = np.asarray(det.points, dtype=np.float64).reshape(N_LANDMARKS, 2)
            log.info("%s: detected again without the worn pieces, confidence %.3f", name, conf)
    lifted = _onto_mesh(mesh, view_pts, lift_raster, lift_tris, detected, config,
                        render_config, vmask, oriented, eye_seeds, dense, lift_index)
    recentred = lifted.pop("recentred")
    ids = lifted["vertex_ids"]
    kind = np.where(lifted["corrected"], "corrected", "detected").astype("<U9")
    if seeds is not None:
        _seeded_kinds(seeds, det, ids, kind, recentred)
    on_mesh = ids >= 0
    used = used_subset & on_mesh
    _check_found(name, used, used_subset, config, {
        "raster": raster, "confidence": conf, "view": view, "views_tried": tried,
        "points": detected})
    vpix = np.full((N_LANDMARKS, 2), np.nan)
    vpix[on_mesh] = raster.project(view_pts[ids[on_mesh]])
    if dense is not None:  # the copy's render, its face ids naming the mesh's triangles
        raster = copy_raster(raster, dense.origin)
    return LandmarkResult(
        detected=detected, used=used, confidence=conf, view=view, raster=raster,
        source="detector", view_rotation=np.asarray(rot, dtype=np.float64), vertex_pixels=vpix,
        views_tried=tried, detector_figures=dict(det.details), kind=kind, worn=worn, **lifted)
