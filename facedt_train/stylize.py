"""Stylized training scenes: ICT heads warped to cartoon proportions, with drawn-on parts.

Two kinds (:data:`STYLE_KINDS`), both built on an ICT identity + expression *before* the pose
rotation, in the head's own frame (centimetres, +Y up, +Z forward):

* ``anime`` - VRoid-like: eyes x1.2-1.7 wide and taller still, tiny flattened nose, small mouth,
  short chin, large cranium; the eyeballs and eye shells removed and replaced by separate meshes
  in front of the skin hole: an eye-white disc, an iris, a pupil, one or two highlights, an upper
  (and sometimes lower) lash line, brows floating in front of the skin; the head often open at the
  back.
* ``toon`` - closed skin, animal-like: eyes x1.2-1.7 and rounder, wide mouth, no nose bridge, often
  a muzzle pushed forward; eye and mouth holes capped flush with the skin; the eyes either painted
  as dark shapes on the cap or big round white eyeballs with dark pupils in front of it; brows
  painted as dark strips (or absent); a dark mouth cap and often a mouth line; sometimes a dark
  animal nose.

Every warp moves the ICT vertices, so the ICT 68 landmark vertices carry the ground truth with
them (:func:`warp_proportions`). Added parts are appended *after* the ICT points, so
``points[model.landmarks]`` stays the truth. Draws come from the caller's RNG only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STYLE_KINDS", "warp_proportions", "style_parts", "add_accessories", "toon_quantize",
           "scale_about"]

STYLE_KINDS = ("anime", "toon")
_SKIN = ("Face", "HeadAndNeck")


def scale_about(points, centre, radius, factor):
    """(n, 3) points within ~``radius`` of ``centre`` (3,) scaled by ``factor`` (3,) about it,
    weight 1 inside radius/2 falling smoothly to 0 at ``radius``."""
    d = np.linalg.norm(points - centre, axis=1)
    w = np.clip((radius - d) / (0.5 * radius), 0.0, 1.0)
    w = w * w * (3 - 2 * w)
    return points + w[:, None] * (points - centre) * (np.asarray(factor, float) - 1.0)


def _smooth(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def warp_proportions(points, lm, rng, kind):
    """Stylized proportions of a (n, 3) head; ``lm`` (68,) landmark vertex ids.

    Returns (warped points (n, 3), params dict). Eyes are scaled about their centres, the nose
    about its base, the mouth about its centre, the chin pulled up, the cranium enlarged; ``toon``
    also flattens the nose bridge and may push a muzzle forward.
    """
    p = np.array(points, dtype=np.float64)
    eye = float(np.linalg.norm(p[lm[36]] - p[lm[45]]))
    sx = rng.uniform(1.2, 1.7)
    sy = sx * (rng.uniform(1.1, 1.5) if kind == "anime" else rng.uniform(1.2, 1.7))
    sz = rng.uniform(1.0, 1.3)
    for grp in (slice(36, 42), slice(42, 48)):
        c = p[lm[grp]].mean(axis=0)
        p = scale_about(p, c, 0.45 * eye, (sx, sy, sz))
    ns = rng.uniform(0.3, 0.7) if kind == "anime" else rng.uniform(0.4, 0.9)
    nz = rng.uniform(0.15, 0.5)
    base = p[lm[31:36]].mean(axis=0)
    p = scale_about(p, base, 0.5 * eye, (ns, ns, nz))
    bridge = kind == "toon" and rng.random() < 0.7
    if bridge:  # no nose bridge: the bridge sinks to the eyes' depth
        c = p[lm[27:31]].mean(axis=0)
        c[2] = p[lm[[39, 42]], 2].mean()
        p = scale_about(p, c, 0.4 * eye, (1.0, 1.0, rng.uniform(0.1, 0.4)))
    mw = rng.uniform(0.6, 1.0) if kind == "anime" else rng.uniform(1.2, 1.7)
    mc = p[lm[48:68]].mean(axis=0)
    p = scale_about(p, mc, 0.65 * eye, (mw, rng.uniform(0.8, 1.1), 1.0))
    muzzle = 0.0
    if kind == "toon" and rng.random() < 0.5:
        muzzle = rng.uniform(0.08, 0.3) * eye
        c = 0.5 * (p[lm[33]] + p[lm[51]])
        d = np.linalg.norm((p - c)[:, :2], axis=1)
        front = p[:, 2] > c[2] - 0.4 * eye
        p[:, 2] += muzzle * _smooth((0.55 * eye - d) / (0.3 * eye)) * front
    chin_f = rng.uniform(0.55, 0.9)
    chin = p[lm[8]]
    p = scale_about(p, chin + [0, 0.3 * eye, 0], 0.7 * eye, (1.0, chin_f, 1.0))
    head_f = rng.uniform(1.0, 1.3)
    if head_f > 1.0:
        brow_y = p[lm[17:27], 1].max()
        c = np.array([0.0, brow_y, p[lm[[36, 45]], 2].mean() - 0.8 * eye])
        w = _smooth((p[:, 1] - brow_y) / (0.6 * eye))
        p = c + (p - c) * (1.0 + (head_f - 1.0) * w)[:, None]
    return p, {"eye_x": sx, "eye_y": sy, "nose": ns, "mouth": mw, "chin": chin_f,
               "head": head_f, "muzzle": muzzle, "no_bridge": bool(bridge)}


# ----------------------------------------------------------------------------- part meshes
def _closed_curve(pts, n):
    """Periodic Catmull-Rom through (k, 3) points -> (n, 3)."""
    k = len(pts)
    t = np.arange(n) * k / n
    i = np.floor(t).astype(int)
    u = (t - i)[:, None]
    p0, p1, p2, p3 = (pts[(i + o) % k] for o in (-1, 0, 1, 2))
    return 0.5 * ((2 * p1) + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u ** 2
                  + (-p0 + 3 * p1 - 3 * p2 + p3) * u ** 3)


def _open_curve(pts, n):
    """Catmull-Rom through (k, 3) points (ends repeated) -> (n, 3)."""
    ext = np.concatenate([pts[:1], pts, pts[-1:]])
    k = len(pts) - 1
    t = np.linspace(0, k, n)
    i = np.minimum(np.floor(t).astype(int), k - 1)
    u = (t - i)[:, None]
    p0, p1, p2, p3 = ext[i], ext[i + 1], ext[i + 2], ext[i + 3]
    return 0.5 * ((2 * p1) + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u ** 2
                  + (-p0 + 3 * p1 - 3 * p2 + p3) * u ** 3)


def _facing(tris, pts):
    """Triangles re-wound to face +Z (the head's front)."""
    n = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    tris = tris.copy()
    flip = n[:, 2] < 0
    tris[flip] = tris[flip][:, ::-1]
    return tris


def _fan(outline, centre):
    """A disc: (k, 3) outline + centre -> points (k + 1, 3), triangles (k, 3) facing +Z."""
    pts = np.vstack([outline, centre[None]])
    k = len(outline)
    tris = np.stack([np.full(k, k), np.arange(k), (np.arange(k) + 1) % k], axis=1)
    return pts, _facing(tris, pts)


def _strip(curve, half_width, dz, taper=True):
    """A ribbon along a (k, 3) curve in the XY plane, ``half_width`` (k,) or float, moved +Z."""
    k = len(curve)
    tan = np.gradient(curve[:, :2], axis=0)
    nrm = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-9)
    hw = np.broadcast_to(np.asarray(half_width, float), (k,)).copy()
    if taper:
        hw *= np.sin(np.linspace(0.15, np.pi - 0.15, k)) ** 0.5
    a = curve.copy()
    b = curve.copy()
    a[:, :2] += nrm * hw[:, None]
    b[:, :2] -= nrm * hw[:, None]
    pts = np.vstack([a, b])
    pts[:, 2] += dz
    i = np.arange(k - 1)
    tris = np.concatenate([np.stack([i, i + 1, k + i], 1), np.stack([i + 1, k + i + 1, k + i], 1)])
    return pts, _facing(tris, pts)


def _ellipse(centre, rx, ry, n=20):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    out = np.repeat(centre[None], n, axis=0).astype(np.float64)
    out[:, 0] += rx * np.cos(a)
    out[:, 1] += ry * np.sin(a)
    return out


def _on_plane(xy_pts, plane, dz):
    """Set Z of (k, 3) points from plane (a, b, c): z = a x + b y + c, plus ``dz``."""
    out = np.array(xy_pts, dtype=np.float64)
    out[:, 2] = plane[0] * out[:, 0] + plane[1] * out[:, 1] + plane[2] + dz
    return out


def _fit_plane(pts):
    A = np.c_[pts[:, 0], pts[:, 1], np.ones(len(pts))]
    return np.linalg.lstsq(A, pts[:, 2], rcond=None)[0]


def _sphere(centre, radius, n_lat=12, n_lon=20):
    """UV sphere: points (m, 3), triangles facing outward."""
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    pts = np.vstack([ring, [[0, 1, 0]], [[0, -1, 0]]])
    top, bot = len(ring), len(ring) + 1
    tris = []
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            c, d = a + n_lon, b + n_lon
            tris += [[a, c, b], [b, c, d]]
    for j in range(n_lon):
        tris.append([top, j, (j + 1) % n_lon])
        o = (n_lat - 2) * n_lon
        tris.append([bot, o + (j + 1) % n_lon, o + j])
    tris = np.array(tris)
    n = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    out = np.einsum("ij,ij->i", n, pts[tris].mean(1)) < 0
    tris[out] = tris[out][:, ::-1]
    return pts * radius + centre, tris, pts


class _Parts:
    """Accumulates part meshes (points, triangles, per-triangle albedo)."""

    def __init__(self, base):
        self.pts = [np.asarray(base, np.float64)]
        self.tris, self.alb = [], []
        self.n = len(base)

    def add(self, pts, tris, albedo):
        self.pts.append(pts)
        self.tris.append(tris + self.n)
        self.alb.append(np.broadcast_to(np.asarray(albedo, float), (len(tris),)).copy())
        self.n += len(pts)

    def arrays(self):
        if not self.tris:
            return self.pts[0], np.zeros((0, 3), np.int64), np.zeros(0)
        return np.vstack(self.pts), np.concatenate(self.tris), np.concatenate(self.alb)


def _anime_eye(parts, p, ids, rng, eye_w):
    contour = _closed_curve(p[ids], 30)
    c = contour.mean(axis=0)
    plane = _fit_plane(contour)
    push = rng.uniform(0.08, 0.3)
    white = _on_plane(c + (contour - c) * rng.uniform(1.05, 1.2), plane, -push)
    parts.add(*_fan(white, _on_plane(c[None], plane, -push - 0.05)[0]), rng.uniform(0.85, 1.0))
    h = np.ptp(contour[:, 1])
    gaze = np.array([rng.uniform(-0.1, 0.1) * eye_w, rng.uniform(-0.1, 0.05) * eye_w, 0])
    rx = rng.uniform(0.25, 0.4) * eye_w
    ry = min(rx * rng.uniform(1.1, 1.5), 0.75 * max(h, 1e-3))
    ic = c + gaze
    iris_alb = rng.uniform(0.1, 0.5)
    parts.add(*_fan(_on_plane(_ellipse(ic, rx, ry), plane, -push + 0.03),
                    _on_plane(ic[None], plane, -push + 0.03)[0]), iris_alb)
    parts.add(*_fan(_on_plane(_ellipse(ic, 0.45 * rx, 0.45 * ry), plane, -push + 0.05),
                    _on_plane(ic[None], plane, -push + 0.05)[0]), iris_alb * 0.3)
    for k in range(1 + int(rng.random() < 0.5)):
        hc = ic + [(-0.35 + 0.6 * k) * rx, (0.35 - 0.7 * k) * ry, 0]
        r = rng.uniform(0.12, 0.25) * rx * (1 - 0.4 * k)
        parts.add(*_fan(_on_plane(_ellipse(hc, r, r, 12), plane, -push + 0.07),
                        _on_plane(hc[None], plane, -push + 0.07)[0]), 1.0)
    # upper lash line along the lid from corner to corner (ids[0] .. ids[3])
    up = _open_curve(p[ids[:4]], 24)
    if rng.random() < 0.6:  # a wing past the outer corner
        far = 0 if abs(up[0, 0]) > abs(up[-1, 0]) else -1
        tip = up[far] + [np.sign(up[far, 0]) * rng.uniform(0.05, 0.2) * eye_w,
                         rng.uniform(0.0, 0.1) * eye_w, 0]
        up = np.vstack([tip[None], up]) if far == 0 else np.vstack([up, tip[None]])
    parts.add(*_strip(up, rng.uniform(0.04, 0.1) * eye_w, rng.uniform(0.05, 0.15)),
              rng.uniform(0.03, 0.2))
    if rng.random() < 0.4:
        lo = _open_curve(p[np.r_[ids[3:], ids[:1]]], 16)
        parts.add(*_strip(lo, rng.uniform(0.015, 0.04) * eye_w, 0.05), rng.uniform(0.05, 0.4))


def _brow(parts, p, ids, rng, eye, dz, painted):
    curve = _open_curve(p[ids], 20)
    curve[:, 1] += rng.uniform(-0.05, 0.08) * eye
    parts.add(*_strip(curve, rng.uniform(0.03, 0.08) * eye, dz, taper=True),
              rng.uniform(0.05, 0.35) if painted else rng.uniform(0.05, 0.4))


def _cap(parts, p, ids, scale, dz, albedo):
    contour = _closed_curve(p[ids], 30)
    c = contour.mean(axis=0)
    plane = _fit_plane(contour)
    ring = _on_plane(c + (contour - c) * scale, plane, dz)
    parts.add(*_fan(ring, _on_plane(c[None], plane, dz)[0]), albedo)


def style_parts(model, p, keep, rng, kind, plain=False, accessories=None):
    """Part meshes and triangle selection of a stylized head (head frame, before the pose).

    p : (n, 3) warped ICT points; keep : (t,) bool ICT triangles kept so far (updated here);
    ``plain``: the scene is rendered with one albedo (as the pipeline renders a USD stage, where
    painted shapes do not show), so ``toon`` eyes are mostly round eyeballs (geometry);
    ``accessories``: None, or the RNG of the ears, hair and hats added by
    :func:`add_accessories` (its own stream, so the rest of the scene is drawn as without).
    Returns (points (n + m, 3), ICT triangle ids kept (k,), extra triangles (e, 3) into the
    points, ICT albedo (k,), extra albedo (e,), flags dict).
    """
    lm = model.landmarks
    eye = float(np.linalg.norm(p[lm[36]] - p[lm[45]]))
    skin = rng.uniform(0.6, 1.0)
    shells = ("LacrimalFluid", "EyeBlend", "EyeOcclusion", "Eyelashes", "EyeSocket")
    keep &= ~model.comp_mask(shells)
    keep &= ~model.comp_mask(("Eyeball",))
    parts = _Parts(p)
    flags = {}
    ict_alb = np.full(len(model.triangles), skin)
    ict_alb[model.comp_mask(("MouthSocket", "GumsAndTongue"))] *= rng.uniform(0.15, 0.4)
    ict_alb[model.comp_mask(("Teeth",))] = rng.uniform(0.8, 1.0)
    if kind == "anime":
        if rng.random() < 0.5:  # open at the back
            tri_z = p[model.triangles].mean(axis=1)[:, 2]
            cut = p[lm[[0, 16]], 2].mean() + rng.uniform(-0.3, 0.1) * eye
            tri_y = p[model.triangles].mean(axis=1)[:, 1]
            keep &= ~(model.comp_mask(_SKIN) & (tri_z < cut) & (tri_y > p[lm[8], 1]))
            flags["open_back"] = True
        for ids in (lm[36:42], lm[42:48]):
            _anime_eye(parts, p, ids, rng, float(np.linalg.norm(p[ids[0]] - p[ids[3]])))
        if rng.random() < 0.9:
            dz = rng.uniform(0.1, 0.5)
            _brow(parts, p, lm[17:22], rng, eye, dz, False)
            _brow(parts, p, lm[22:27], rng, eye, dz, False)
    else:
        keep &= ~model.comp_mask(("MouthSocket", "GumsAndTongue", "Teeth"))
        mouth_dark = rng.uniform(0.05, 0.3)
        _cap(parts, p, lm[60:68], 1.15, -0.05, mouth_dark)
        if rng.random() < 0.5:  # a mouth line through the corners and the inner lip
            line = _open_curve(p[lm[[48, 61, 62, 63, 54]]], 24)
            parts.add(*_strip(line, rng.uniform(0.015, 0.04) * eye, 0.08, taper=True),
                      mouth_dark)
        round_eyes = rng.random() < (0.85 if plain else 0.5)
        flags["round_eyes"] = bool(round_eyes)
        for ids in (lm[36:42], lm[42:48]):
            _cap(parts, p, ids, 1.2, -0.05, skin)  # closed skin over the eye hole
            ew = float(np.linalg.norm(p[ids[0]] - p[ids[3]]))
            contour = p[ids]
            c = contour.mean(axis=0)
            if round_eyes:
                r = 0.5 * ew * rng.uniform(0.85, 1.1)
                centre = c + [0, 0, rng.uniform(-0.5, 0.1) * r]
                sp, st, unit = _sphere(centre, r)
                gaze = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.1), 1.0])
                gaze /= np.linalg.norm(gaze)
                ang = np.arccos(np.clip(unit[st].mean(axis=1) @ gaze, -1, 1))
                lim = np.radians(rng.uniform(18, 40))
                alb = np.where(ang < lim, rng.uniform(0.03, 0.25), rng.uniform(0.85, 1.0))
                parts.add(sp, st, alb)
            else:
                plane = _fit_plane(_closed_curve(contour, 30))
                ring = _closed_curve(contour, 30)
                sc = rng.uniform(0.7, 1.1)
                ring = _on_plane(c + (ring - c) * [sc, sc * rng.uniform(0.9, 1.4), 1], plane,
                                 0.04)
                parts.add(*_fan(ring, _on_plane(c[None], plane, 0.04)[0]),
                          rng.uniform(0.03, 0.25))
                if rng.random() < 0.5:
                    hc = c + [-0.15 * ew, 0.1 * ew, 0]
                    r = rng.uniform(0.06, 0.12) * ew
                    parts.add(*_fan(_on_plane(_ellipse(hc, r, r, 12), plane, 0.08),
                                    _on_plane(hc[None], plane, 0.08)[0]), 1.0)
        if rng.random() < 0.7:
            _brow(parts, p, lm[17:22], rng, eye, 0.06, True)
            _brow(parts, p, lm[22:27], rng, eye, 0.06, True)
        if rng.random() < 0.5:  # an animal nose
            r = rng.uniform(0.06, 0.13) * eye
            sp, st, _ = _sphere(p[lm[30]] + [0, 0, -0.3 * r], r, 8, 14)
            sp[:, 1] = p[lm[30], 1] + (sp[:, 1] - p[lm[30], 1]) * 0.75
            parts.add(sp, st, rng.uniform(0.03, 0.2))
    if accessories is not None:
        flags.update(add_accessories(parts, p, model, accessories, kind))
    pts, extra_tris, extra_alb = parts.arrays()
    tri_sel = np.flatnonzero(keep)
    return pts, tri_sel, extra_tris, ict_alb[tri_sel], extra_alb, flags


# ----------------------------------------------------------------------------- head accessories
def _cone(base, axis, radius, height, n=14):
    """A closed cone: base centre (3,), unit ``axis`` (3,) -> points (n + 2, 3), triangles facing
    outward."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(axis, a)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = base + radius * (np.cos(t)[:, None] * a + np.sin(t)[:, None] * b)
    pts = np.vstack([ring, base + height * axis, base])
    i = np.arange(n)
    tris = np.concatenate([np.stack([i, (i + 1) % n, np.full(n, n)], 1),
                           np.stack([(i + 1) % n, i, np.full(n, n + 1)], 1)])
    centre = base + 0.3 * height * axis
    nrm = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    inward = np.einsum("ij,ij->i", nrm, pts[tris].mean(1) - centre) < 0
    tris[inward] = tris[inward][:, ::-1]
    return pts, tris


def _ellipsoid(centre, radii, axis=None, n_lat=10, n_lon=16):
    """An ellipsoid (radii (3,) along x, y, z; its y axis turned onto unit ``axis``)."""
    _, tris, unit = _sphere(np.zeros(3), 1.0, n_lat, n_lon)
    pts = unit * np.asarray(radii, float)
    if axis is not None:
        y = np.asarray(axis, float) / np.linalg.norm(axis)
        x = np.cross(y, [0.0, 0.0, 1.0] if abs(y[2]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        pts = pts @ np.stack([x, y, np.cross(x, y)])
    return pts + centre, tris


def _surface_point(cranium, centre, direction):
    """The cranium point (k, 3) farthest along ``direction`` (3,) within ~25 deg of it."""
    v = cranium - centre
    d = np.linalg.norm(v, axis=1)
    cos = v @ direction / np.maximum(d, 1e-9)
    near = cos > 0.9
    if not near.any():
        near = cos >= cos.max()
    return cranium[near][np.argmax((v @ direction)[near])]


def add_accessories(parts, p, model, rng, kind):
    """Ears, hair, hair spikes and hats on the cranium of a stylized head (head frame).

    They change the silhouette above and beside the face (the detector's start hypotheses
    hang from the silhouette box) and never cover the face: every part lies above the brows or
    beside and behind the face. ``parts`` (:class:`_Parts`) receives them; returns flags.
    """
    lm = model.landmarks
    eye = float(np.linalg.norm(p[lm[36]] - p[lm[45]]))
    skin_ids = [i for i, n in enumerate(model.component_names) if n in _SKIN]
    brow_y = p[lm[17:27], 1].max()
    face_z = p[lm[[36, 45]], 2].mean()
    skin = p[np.isin(model.vertex_comp, skin_ids)]
    cranium = skin[skin[:, 1] > brow_y + 0.1 * eye]
    lo, hi = cranium.min(0), cranium.max(0)
    ch = 0.5 * (lo + hi)
    ch[1] = brow_y
    rh = 0.5 * (hi - lo)
    flags = {}
    alb = rng.uniform(0.05, 1.0)
    if rng.random() < (0.6 if kind == "toon" else 0.3):  # ears
        shape = str(rng.choice(["cone", "round", "long"]))
        ang = np.radians(rng.uniform(5, 80))
        back = rng.uniform(-0.2, 0.5)
        size = rng.uniform(0.25, 0.65) * eye
        length = size * (rng.uniform(1.0, 2.2) if shape == "cone" else
                         rng.uniform(0.8, 1.2) if shape == "round" else rng.uniform(2.5, 4.5))
        for side in (-1.0, 1.0):
            d = np.array([side * np.sin(ang), np.cos(ang), -back])
            d /= np.linalg.norm(d)
            base = _surface_point(cranium, ch, d)
            axis = d + [side * rng.uniform(-0.15, 0.15), 0, -rng.uniform(0, 0.3)]
            axis /= np.linalg.norm(axis)
            if shape == "cone":
                parts.add(*_cone(base - 0.15 * length * axis, axis, size, length), alb)
            else:
                r = (size, 0.5 * length, size * rng.uniform(0.3, 0.8))
                parts.add(*_ellipsoid(base + 0.3 * length * axis, r, axis), alb)
        flags["ears"] = shape
    if rng.random() < (0.3 if kind == "toon" else 0.6):  # hair: a cap over the cranium
        hair = rng.uniform(0.05, 0.9)
        line = brow_y + rng.uniform(0.15, 0.6) * eye
        rad = rh * rng.uniform(1.04, 1.2, 3)
        cen = ch + [0, rng.uniform(0.0, 0.3) * rh[1], -rng.uniform(0.0, 0.15) * rh[2]]
        hp, ht = _ellipsoid(cen, rad, n_lat=16, n_lon=24)
        tc = hp[ht].mean(1)
        ok = (tc[:, 1] > line) | (tc[:, 2] < face_z - 0.6 * eye)
        ok &= tc[:, 1] > p[lm[8], 1]  # not below the chin
        parts.add(hp, ht[ok], hair)
        flags["hair"] = True
        if rng.random() < 0.5:  # spikes or tufts
            for _ in range(int(rng.integers(3, 10))):
                a = rng.uniform(-1.3, 1.3)
                d = np.array([np.sin(a), np.cos(a), -rng.uniform(0.0, 0.8)])
                d /= np.linalg.norm(d)
                base = cen + d * rad * 0.95
                parts.add(*_cone(base, d, rng.uniform(0.1, 0.3) * eye,
                                 rng.uniform(0.3, 1.3) * eye, 8), hair)
            flags["spikes"] = True
        if kind == "anime" and rng.random() < 0.4:  # side locks beside and behind the cheeks
            for side in (-1.0, 1.0):
                top = np.array([side * rh[0] * rng.uniform(0.85, 1.05), line,
                                face_z - rng.uniform(0.5, 0.9) * eye])
                ln = rng.uniform(0.6, 1.4) * eye
                parts.add(*_ellipsoid(top - [0, 0.5 * ln, 0],
                                      (rng.uniform(0.15, 0.35) * eye, 0.5 * ln, 0.3 * eye)), hair)
            flags["side_locks"] = True
    if rng.random() < 0.15:  # a hat on top
        top = _surface_point(cranium, ch, np.array([0.0, 1.0, 0.0]))
        tilt = np.radians(rng.uniform(-15, 15))
        axis = np.array([np.sin(tilt), np.cos(tilt), -rng.uniform(0, 0.3)])
        axis /= np.linalg.norm(axis)
        r = rh[0] * rng.uniform(0.5, 0.95)
        h = rng.uniform(0.5, 2.0) * eye
        hat = rng.uniform(0.05, 1.0)
        if rng.random() < 0.5:
            parts.add(*_cone(top - 0.3 * eye * axis, axis, r, h), hat)
        else:
            parts.add(*_ellipsoid(top + 0.5 * h * axis, (r, 0.5 * h, r), axis, 6, 16), hat)
        if rng.random() < 0.5:  # a brim
            parts.add(*_ellipsoid(top, (r * rng.uniform(1.3, 1.8), 0.04 * eye,
                                        r * rng.uniform(1.3, 1.8)), axis, 4, 20), hat)
        flags["hat"] = True
    return flags


def toon_quantize(image, valid, levels):
    """(H, W) uint8 image posterised to ``levels`` grey bands inside ``valid`` (cel shading)."""
    img = image.astype(np.float64)
    v = img[valid]
    if not len(v):
        return image
    lo, hi = np.percentile(v, 2), np.percentile(v, 98)
    q = np.clip((img - lo) / max(hi - lo, 1.0), 0, 1)
    q = np.round(q * (levels - 1)) / (levels - 1)
    out = np.where(valid, np.clip(lo + q * (hi - lo), 1, 255), 0)
    return out.astype(np.uint8)
