"""Training and test scenes for the SDM detector: ICT-FaceKit heads rendered by :mod:`raster`.

Each scene is drawn from its own RNG ``np.random.default_rng([stream, index])``. Training uses
stream :data:`TRAIN_STREAM`; the held-out test set (benchmarks, tests) uses
:data:`HELDOUT_STREAM`, so held-out identities, expressions and poses are independent draws that
the training never saw.

Variants (``kind``):

* ``default`` - the whole mesh (every component, shells opaque) with :func:`render`'s default
  shading: exactly what the pipeline renders from a USD holding the ICT head.
* ``styled`` - shells removed, iris and pupil painted on the eyeballs, per-part albedo, random
  light.
* ``mask`` - only the Face component (or its narrow area), eye and mouth holes open.
* ``parts`` - no eyeballs and/or no mouth interior.
* ``lowpoly`` - vertex-clustering decimation and/or flat shading (unwelded triangles).
* ``anime`` / ``toon`` (:data:`STYLE_KINDS`, :mod:`facedt_train.stylize`) - cartoon proportions
  and drawn-on parts: separate eye-white / iris / highlight / lash / brow meshes in front of the
  skin (``anime``), or closed skin with painted or round eyes and animal-like muzzles (``toon``);
  either may be decimated, flat-shaded and/or cel-shaded. Drawn only with ``stylized > 0`` (the
  share of such scenes) or asked for by ``kind``; the decision comes from its own RNG
  ``default_rng([stream, index, 1])`` and the style from ``default_rng([stream, index, 2])``, so
  with ``stylized=0`` every scene is bitwise what it was before the stylized kinds existed.
* ``scan`` - what a structured-light or single-view photogrammetry scanner gives: the head (no
  shells, no lashes) seen from a scanner at a near-frontal direction of its own, kept as the one
  sheet of triangles visible from there (eyeballs and teeth fused to the skin: no lid or lip
  opening), cut where the depth jumps (cracks along the nose, the lids and the lips, ragged
  sides), half of them cut below the chin, then posed and rendered as
  any scene (the pipeline's shading). Drawn only when asked for by ``kind`` (the trainers add
  such scenes at indices from :data:`SCAN_FIRST` on, so the other scenes are as they were); the
  sheet is drawn from ``default_rng([stream, index, 5])``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facedt_train.stylize import STYLE_KINDS, style_parts, toon_quantize, warp_proportions
from facedt_usd.landmarks.correct import vertex_visibility
from facedt_usd.mesh import triangulate
from facedt_usd.raster import render

__all__ = ["ICTModel", "Scene", "make_scene", "rotation", "TRAIN_STREAM", "HELDOUT_STREAM", "KINDS",
           "STYLE_KINDS", "SCAN_KIND", "SCAN_FIRST"]

TRAIN_STREAM = 20190
HELDOUT_STREAM = 777001
KINDS = ("default", "styled", "mask", "parts", "lowpoly")
SCAN_KIND = "scan"
SCAN_FIRST = 300_000  # index of the first extra scan scene of a training stream
_KIND_P = np.array([0.5, 0.14, 0.16, 0.1, 0.1])
_SHELLS = ("LacrimalFluid", "EyeBlend", "EyeOcclusion")
_INTERIOR = ("MouthSocket", "GumsAndTongue", "Teeth")


def rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """(3, 3) rotation, angles in degrees: yaw about +Y, pitch about +X, roll about +Z."""
    y, p, r = np.radians([yaw, pitch, roll])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return rz @ rx @ ry


class ICTModel:
    """The ICT-FaceKit arrays needed to synthesise scenes (loaded once)."""

    def __init__(self, path):
        d = np.load(Path(path))
        self.neutral = d["neutral"].astype(np.float64)
        self.identity_modes = d["identity_modes"].astype(np.float32)
        self.expression_modes = d["expression_modes"].astype(np.float32)
        self.expression_names = [str(s) for s in d["expression_names"]]
        self.landmarks = d["landmarks68"].astype(np.int64)
        self.triangles, _ = triangulate(d["face_vertex_counts"], d["face_vertex_indices"],
                                        len(self.neutral))
        names = [str(s) for s in d["component_names"]]
        ranges = d["component_vertex_ranges"]
        comp = np.empty(len(self.neutral), np.int64)
        for i, (a, b) in enumerate(ranges):
            comp[a : b + 1] = i
        self.component_names = names
        self.tri_comp = comp[self.triangles[:, 0]]
        self.vertex_comp = comp
        self.tri_min_vertex = self.triangles.min(axis=1)
        self.tri_max_vertex = self.triangles.max(axis=1)
        self.eyeballs = [names.index("EyeballLeft"), names.index("EyeballRight")]

    def comp_mask(self, prefixes) -> np.ndarray:
        """(t,) bool: triangles of components whose name starts with one of ``prefixes``."""
        ids = [i for i, n in enumerate(self.component_names) if n.startswith(tuple(prefixes))]
        return np.isin(self.tri_comp, ids)


@dataclass
class Scene:
    """A rendered scene: image (H, W) uint8, valid (H, W) bool, truth (68, 2) float64."""

    image: np.ndarray
    valid: np.ndarray
    truth: np.ndarray
    kind: str
    params: dict


def _decimate(points, tris, cell):
    """Vertex-clustering decimation: (n,3), (t,3) -> new points, triangles, (n,) cluster of each
    point."""
    newp, t, inv, ok = _decimate_kept(points, tris, cell)
    return newp, t[ok], inv


def _decimate_kept(points, tris, cell):
    """As :func:`_decimate`, but all (t, 3) re-indexed triangles and the (t,) bool kept mask."""
    key = np.floor(points / cell).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    sums = np.zeros((inv.max() + 1, 3))
    np.add.at(sums, inv, points)
    cnt = np.bincount(inv)
    newp = sums / cnt[:, None]
    t = inv[tris]
    ok = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
    return newp, t, inv, ok


def make_scene(model: ICTModel, stream: int, index: int, resolution: int = 288,
               kind: str | None = None, yaw: float | None = None,
               identity_sigma: float | None = None,
               expressions: bool | None = None, stylized: float = 0.0,
               accessories: bool = False) -> Scene:
    """Render scene ``index`` of RNG stream ``stream`` (optionally forcing some factors).

    Without ``yaw`` the yaw is drawn uniformly in +/-32 degrees. ``stylized`` in [0, 1]: the share
    of scenes (drawn without ``kind``) that become one of :data:`STYLE_KINDS`. ``accessories``:
    stylized heads may wear ears, hair and hats (:func:`stylize.add_accessories`, drawn from
    ``default_rng([stream, index, 3])``; the rest of the scene is bitwise as without).
    """
    rng = np.random.default_rng([stream, index])
    if kind is None:
        kind = str(rng.choice(KINDS, p=_KIND_P))
        if stylized > 0:
            pick = np.random.default_rng([stream, index, 1])
            if pick.random() < stylized:
                kind = STYLE_KINDS[int(pick.integers(len(STYLE_KINDS)))]
    sig = identity_sigma
    if sig is None:
        sig = 1.5 if rng.random() > 0.12 else 2.5
    w_id = rng.normal(0.0, sig, size=len(model.identity_modes)).astype(np.float32)
    pts = model.neutral + np.tensordot(w_id, model.identity_modes, axes=1)
    want_expr = rng.random() < 0.75 if expressions is None else expressions
    e = np.zeros(len(model.expression_modes), np.float32)
    if want_expr:
        k = int(rng.integers(1, 5))
        e[rng.choice(len(e), size=k, replace=False)] = rng.uniform(0.2, 1.0, size=k)
        if rng.random() < 0.3:
            e[model.expression_names.index("jawOpen")] = rng.uniform(0.5, 1.0)
        pts = pts + np.tensordot(e, model.expression_modes, axes=1)
    yw = rng.uniform(-32.0, 32.0) if yaw is None else yaw
    pitch, roll = rng.uniform(-20, 20), rng.uniform(-10, 10)
    if yaw is not None:
        pitch, roll = pitch * 0.25, roll * 0.25
    params = {"yaw": yw, "pitch": pitch, "roll": roll, "sigma": sig, "expr": bool(want_expr),
              "stream": stream, "index": index}
    if kind in STYLE_KINDS:
        return _styled_scene(model, pts, kind, rot_angles=(yw, pitch, roll),
                             rng=np.random.default_rng([stream, index, 2]),
                             resolution=resolution, params=params,
                             acc_rng=(np.random.default_rng([stream, index, 3]) if accessories
                                      else None))
    centre = pts[model.landmarks].mean(axis=0)
    rot = rotation(yw, pitch, roll)
    if kind == SCAN_KIND:
        return _scan_scene(model, pts - centre, rot, np.random.default_rng([stream, index, 5]),
                           resolution, params)
    pts = (pts - centre) @ rot.T

    tris = model.triangles
    keep = np.ones(len(tris), bool)
    albedo = light = None
    paint_eyes = False
    if kind != "default":
        light = np.array([rng.uniform(-1, 1), rng.uniform(-0.6, 1), rng.uniform(0.4, 1.5)])
        albedo = np.full(len(tris), rng.uniform(0.55, 1.0))
    if kind == "styled":
        keep &= ~model.comp_mask(_SHELLS)
        albedo[model.comp_mask(("MouthSocket", "GumsAndTongue"))] *= 0.3
        albedo[model.comp_mask(("Teeth",))] = 0.9
        albedo[model.comp_mask(("Eyelashes",))] *= 0.2
        paint_eyes = True
    elif kind == "mask":
        limit = 9408 if rng.random() < 0.6 else 6705
        keep &= model.tri_max_vertex <= limit
        if rng.random() < 0.5:
            keep |= model.comp_mask(("Eyeball",))
            paint_eyes = True
    elif kind == "parts":
        r = rng.random()
        if r < 0.66:
            keep &= ~model.comp_mask(("Eyeball",) + _SHELLS)
        if r > 0.33:
            keep &= ~model.comp_mask(_INTERIOR)
    tri_sel = np.flatnonzero(keep)
    t_use = tris[tri_sel]
    p_use = pts
    alb = None if albedo is None else albedo[tri_sel]
    if kind == "lowpoly":
        if rng.random() < 0.6:
            cell = rng.uniform(0.25, 0.7)  # centimetres
            p_use, t_use, _ = _decimate(pts, t_use, cell)
            alb = None if alb is None else np.full(len(t_use), float(albedo[0]))
            paint_eyes = False
        if rng.random() < 0.6:  # flat shading: unweld
            p_use = p_use[t_use].reshape(-1, 3)
            t_use = np.arange(len(p_use)).reshape(-1, 3)
    margin = rng.uniform(0.01, 0.12)
    ras = render(p_use, t_use, resolution=resolution, margin=margin, albedo=alb, light=light)
    image = ras.image
    if paint_eyes:
        image = _paint_eyes(model, ras, pts, t_use, tri_sel, rot, rng)
    truth = ras.project(pts[model.landmarks])
    return Scene(image=image, valid=ras.valid, truth=truth, kind=kind, params=params)


def _scan_scene(model, pts, rot, rng, resolution, params):
    """A ``scan`` scene of the (n, 3) head ``pts`` (centred on its landmarks, head frame): the
    sheet a scanner at a near-frontal direction sees, cut where its depth jumps, rendered at
    the scene's pose ``rot`` (3, 3)."""
    tris = model.triangles[~model.comp_mask(_SHELLS + ("Eyelashes",))]
    scanner = rotation(rng.uniform(-15, 15), rng.uniform(-10, 10), 0.0)
    seen = pts @ scanner.T
    ras = render(seen, tris, resolution=512, margin=0.05, shade=False)
    sheet = tris[vertex_visibility(ras, seen, tolerance_px=1.5)[tris].all(axis=1)]
    # facing the scanner: a vertex test alone keeps back faces whose corners are all seen
    sn = np.cross(seen[sheet[:, 1]] - seen[sheet[:, 0]], seen[sheet[:, 2]] - seen[sheet[:, 0]])
    sheet, sn = sheet[sn[:, 2] > 0], sn[sn[:, 2] > 0]
    # cracks where the surface turns away from the scanner (an occluding lid, the nose's
    # sides, the lips' corners) and ragged sides: triangles steeper than the scanner resolves
    keep = sn[:, 2] > rng.uniform(0.1, 0.35) * np.linalg.norm(sn, axis=1)
    if rng.random() < 0.5:  # cut below the chin
        chin = seen[model.landmarks[8], 1]
        keep &= (seen[sheet][..., 1] > chin - rng.uniform(0.0, 3.0)).all(axis=1)
    posed = pts @ rot.T
    out = render(posed, sheet[keep], resolution=resolution, margin=rng.uniform(0.01, 0.12))
    truth = out.project(posed[model.landmarks])
    return Scene(image=out.image, valid=out.valid, truth=truth, kind=SCAN_KIND, params=params)


def _styled_scene(model, pts, kind, rot_angles, rng, resolution, params, acc_rng=None):
    """An ``anime`` / ``toon`` scene of the (n, 3) head ``pts`` (identity and expression
    applied, head frame); the pose is applied after the warp and the parts."""
    lm = model.landmarks
    plain = rng.random() < 0.5  # the pipeline's own render: one albedo, default light
    warped, style = warp_proportions(pts, lm, rng, kind)
    keep = np.ones(len(model.triangles), bool)
    allp, tri_sel, extra, ict_alb, extra_alb, flags = style_parts(model, warped, keep, rng, kind,
                                                                  plain, acc_rng)
    centre = allp[lm].mean(axis=0)
    rot = rotation(*rot_angles)
    allp = (allp - centre) @ rot.T
    n = len(model.neutral)
    t_ict = model.triangles[tri_sel]
    p_use, alb_ict = allp, ict_alb
    low = rng.random()
    if low < 0.3:  # decimate the skin, keep the parts as they are
        cell = rng.uniform(0.25, 0.7)
        newp, t_all, _, ok = _decimate_kept(allp[:n], t_ict, cell)
        t_ict, alb_ict = t_all[ok], ict_alb[ok]
        p_use = np.vstack([newp, allp[n:]])
        extra = extra - n + len(newp)
    tris = np.concatenate([t_ict, extra])
    alb = np.concatenate([alb_ict, extra_alb])
    if rng.random() < 0.3:  # flat shading: unweld
        p_use = p_use[tris].reshape(-1, 3)
        tris = np.arange(len(p_use)).reshape(-1, 3)
    toon = not plain and rng.random() < 0.5
    side = 0.5 if toon else 1.0  # cel shading under a grazing light leaves half a face black
    light = np.array([rng.uniform(-side, side), rng.uniform(-0.4, 0.8), rng.uniform(0.8, 1.5)])
    margin = rng.uniform(0.01, 0.12)
    ras = render(p_use, tris, resolution=resolution, margin=margin,
                 albedo=None if plain else alb, light=None if plain else light)
    image = ras.image
    levels = 0
    if toon:
        levels = int(rng.integers(3, 6))
        image = toon_quantize(image, ras.valid, levels)
    truth = ras.project(allp[lm])
    params = dict(params, style=dict(style, **flags, lowpoly=bool(low < 0.3), toon=levels,
                                         plain=bool(plain)))
    return Scene(image=image, valid=ras.valid, truth=truth, kind=kind, params=params)


def _paint_eyes(model, ras, pts, t_use, tri_sel, rot, rng):
    """Darken iris and pupil on the eyeball pixels, by angle from the cornea apex."""
    image = ras.image.copy()
    rows, cols = np.nonzero(ras.valid)
    fid = ras.face_id[rows, cols]
    orig = tri_sel[fid]
    comp = model.tri_comp[orig]
    iris_rad = np.radians(rng.uniform(30, 40))
    pupil_rad = np.radians(rng.uniform(10, 18))
    dark = rng.uniform(0.15, 0.5)
    for c in model.eyeballs:
        sel = comp == c
        if not sel.any():
            continue
        vids = np.flatnonzero(model.vertex_comp == c)
        centre = pts[vids].mean(axis=0)
        axis = rot @ np.array([0.0, 0.0, 1.0])
        b = ras.bary[rows[sel], cols[sel]].astype(np.float64)
        p = np.einsum("mk,mkd->md", b, pts[t_use[fid[sel]]])
        v = p - centre
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
        ang = np.arccos(np.clip(v @ axis, -1, 1))
        f = np.where(ang < pupil_rad, 0.08, np.where(ang < iris_rad, dark, 1.0))
        rr, cc = rows[sel], cols[sel]
        image[rr, cc] = np.clip(image[rr, cc] * f, 1, 255).astype(np.uint8)
    return image
