"""Stylized test characters with known ground truth (development only; the detector never trains
on them).

    python examples/stylized/make_stylized.py OUTDIR [--only NAME]

Writes, per character, ``OUTDIR/<name>.usda`` (Y up, one ``Xform "Face"`` holding a ``Mesh
"Skin"`` first and the separate part meshes after it, as a TD's asset), ``OUTDIR/<name>.shot.usda``
(the demo's source head and the character as ``/Shot/Target``: ``facedt-usd landmarks
OUTDIR/<name>.shot.usda --target /Shot/Target`` runs on it) and ``OUTDIR/<name>.truth.json``:
vertex ids into the Skin (= the first points of the merged face) of the subject's right eye, left
eye and mouth, and for the ICT-based characters the 68 iBUG landmark ids.

Characters (the geometry is built here, independently of the training scenes of
``facedt_train.stylize``; the ICT identities are draws of ``synth.HELDOUT_STREAM`` at indices
500 000+, which no training reads; MakeHuman is never trained on):

* ``anime-ict`` / ``anime-mh``: VRoid-like. Eyes x1.6 wide and x2.1 tall, nose x0.35 and flat,
  mouth x0.7, chin x0.65, cranium x1.15; the skin open at the back; no eyeballs: a curved
  eye-white shell, an iris lens, two highlights, a lash line with a wing and a brow strip per
  side, each a separate mesh in front of (or inside) the skin's eye hole.
* ``animal-ict`` / ``animal-mh``: cartoon animal. Eyes x1.5 / x1.9, no nose bridge, a muzzle
  pushed forward, nose x0.5, mouth x1.6 wide, chin x0.7, cranium x1.2; the skin *closed* (its eye
  and mouth holes filled by fans welded into the Skin); big round eyeballs with pupil lenses, a
  round animal nose and two ears as separate meshes.

Ground truth: the warps move the skin vertices, so the ICT landmark vertices and MakeHuman's lid
and lip contact vertices (``contacts.json``) stay the truth.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO / "examples"))
sys.path.insert(0, str(REPO))

import ictdata  # noqa: E402

HELDOUT_STREAM = 777001  # = facedt_train.synth.HELDOUT_STREAM (identities never trained on)
CHARACTERS = ("anime-ict", "animal-ict", "anime-mh", "animal-mh")
RIGHT_EYE, LEFT_EYE = slice(36, 42), slice(42, 48)
#: a shot with the demo's source head and the character as the target
SHOT = """#usda 1.0
(
    defaultPrim = "Shot"
    metersPerUnit = 0.01
    upAxis = "Y"
)
def Xform "Shot"
{{
    def Xform "Source" ( prepend references = @{source}@ ) {{ }}
    def Xform "Target" ( prepend references = @{target}@ ) {{ }}
}}
"""


# ----------------------------------------------------------------------------- base faces
def ict_base(index: int | None):
    """Held-out ICT identity (``None``: the model's mean face, the shared ICT head's): dict(points
    (n, 3) cm, tris (t, 3), mouth interior (pts, tris),
    eye_r/eye_l/mouth/nose (3,) centres, truth ids, ids68, ict_ids: the model's vertex of each
    point)."""
    ict = ictdata.load_ict()
    if index is None:
        pts = ict["neutral"].astype(np.float64)
    else:
        rng = np.random.default_rng([HELDOUT_STREAM, index])
        w = rng.normal(0.0, 1.0, ict["identity_modes"].shape[0])
        pts = ictdata.identity(ict, w)
    lm = ict["landmarks68"].astype(np.int64)
    keep = ictdata.vertex_mask(ict, ictdata.SKIN)
    ids, counts, idx = ictdata.polygons_subset(ict, keep)
    tris = ictdata.triangulate(counts, idx)
    pos = np.searchsorted(ids, lm)
    assert (ids[pos] == lm).all()
    inner = ictdata.vertex_mask(ict, ("MouthSocket", "GumsAndTongue", "Teeth"))
    mids, mc, mi = ictdata.polygons_subset(ict, inner)
    p = pts[ids]
    return dict(points=p, tris=tris, mouth_inner=(pts[mids], ictdata.triangulate(mc, mi)),
                eye_r=p[pos[RIGHT_EYE]].mean(0), eye_l=p[pos[LEFT_EYE]].mean(0),
                mouth=p[pos[48:68]].mean(0), nose=p[pos[30]], chin=p[pos[8]],
                truth=dict(eye_right=pos[RIGHT_EYE], eye_left=pos[LEFT_EYE],
                           mouth=pos[48:68]), ids68=pos, mpu=0.01, ict_ids=ids)


def mh_base():
    """MakeHuman's Skin (decimetres) with its lid and lip contact vertices as the truth."""
    from pxr import Usd, UsdGeom

    d = ictdata.shared_data() / "makehuman-faceunits"
    stage = Usd.Stage.Open(str(d / "neutral.usda"))
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin"))
    p = np.asarray(skin.GetPointsAttr().Get(), np.float64)
    counts = np.asarray(skin.GetFaceVertexCountsAttr().Get(), np.int64)
    idx = np.asarray(skin.GetFaceVertexIndicesAttr().Get(), np.int64)
    tris = ictdata.triangulate(counts, idx)
    con = json.loads((d / "contacts.json").read_text())
    truth = {k: np.unique(np.array(con[c]["pairs_upper_lower"]).ravel())
             for k, c in (("eye_right", "eye_right"), ("eye_left", "eye_left"),
                          ("mouth", "lips"))}
    er, el, mo = (p[truth[k]].mean(0) for k in ("eye_right", "eye_left", "mouth"))
    eye = float(np.linalg.norm(er - el))
    near = np.linalg.norm(p[:, :2] - 0.5 * (0.5 * (er + el) + mo)[:2], axis=1) < 0.3 * eye
    nose = p[np.flatnonzero(near)[np.argmax(p[near, 2])]]
    below = (np.abs(p[:, 0]) < 0.1 * eye) & (p[:, 1] < mo[1]) & (p[:, 2] > mo[2] - 0.5 * eye)
    chin = p[np.flatnonzero(below)[np.argmin(p[below, 1])]]
    return dict(points=p, tris=tris, mouth_inner=None, eye_r=er, eye_l=el, mouth=mo, nose=nose,
                chin=chin, truth=truth, ids68=None, mpu=float(UsdGeom.GetStageMetersPerUnit(stage)))


# ----------------------------------------------------------------------------- geometry
def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _scale(p, c, radius, f):
    d = np.linalg.norm(p - c, axis=1)
    w = _smoothstep((radius - d) / (0.5 * radius))
    return p + w[:, None] * (p - c) * (np.asarray(f, float) - 1.0)


def boundary_loops(tris):
    """Closed boundary loops of a triangle mesh: list of (k,) vertex ids, each in the order of
    its triangles' edges (a -> b as the triangle holding it runs)."""
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    b = e[cnt[inv.ravel()] == 1]
    nxt = {int(a): int(c) for a, c in b}
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start and len(loop) >= 3:
            loops.append(np.array(loop))
    return loops


def nearest_loop(loops, p, centre, eye):
    """The loop whose centroid lies nearest ``centre`` (within 0.35 eye distances), or None."""
    best = min(loops, key=lambda lp: np.linalg.norm(p[lp].mean(0) - centre))
    return best if np.linalg.norm(p[best].mean(0) - centre) < 0.35 * eye else None


def _fan_cap(loop, p):
    """Fill a boundary loop with a fan to its centroid: (new point (3,), triangles (k, 3)) with
    the winding of the surrounding skin (the loop runs a -> b in its triangles: cap b -> a)."""
    c = p[loop].mean(axis=0)
    k = len(loop)
    nxt = np.roll(loop, -1)
    return c, np.stack([nxt, loop, np.full(k, -1)], axis=1)


def _rings(outline, centre, depth_profile, n_rings=5):
    """A lens through ``n_rings`` scaled copies of a closed (k, 3) outline towards ``centre``;
    ``depth_profile(s)`` adds +Z at ring scale s (1 = outline, 0 = centre). Faces +Z."""
    k = len(outline)
    pts = []
    for r in range(n_rings):
        s = 1.0 - r / n_rings
        q = centre + (outline - centre) * s
        q = q.copy()
        q[:, 2] += depth_profile(s)
        pts.append(q)
    c = centre.copy()
    c[2] += depth_profile(0.0)
    pts = np.vstack(pts + [c[None]])
    tris = []
    for r in range(n_rings - 1):
        a, b = r * k, (r + 1) * k
        for j in range(k):
            j2 = (j + 1) % k
            tris += [[a + j, a + j2, b + j], [a + j2, b + j2, b + j]]
    last, ci = (n_rings - 1) * k, len(pts) - 1
    tris += [[last + j, last + (j + 1) % k, ci] for j in range(k)]
    return pts, _face_plus_z(np.array(tris), pts)


def _face_plus_z(tris, pts):
    """The triangles, all re-wound together (consistent winding) so that the area-weighted
    normal points at +Z."""
    n = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    return tris[:, ::-1].copy() if n[:, 2].sum() < 0 else tris.copy()


def _ellipse(c, rx, ry, n=24):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    out = np.repeat(np.asarray(c, float)[None], n, axis=0)
    out[:, 0] += rx * np.cos(a)
    out[:, 1] += ry * np.sin(a)
    return out


def _ribbon(curve, hw, dz):
    """A tapered ribbon (thickness ``hw`` (k,)) along a (k, 3) curve, moved +Z by ``dz``."""
    tan = np.gradient(curve[:, :2], axis=0)
    nrm = np.stack([-tan[:, 1], tan[:, 0]], 1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    a, b = curve.copy(), curve.copy()
    a[:, :2] += nrm * hw[:, None]
    b[:, :2] -= nrm * hw[:, None]
    pts = np.vstack([a, b])
    pts[:, 2] += dz
    k = len(curve)
    i = np.arange(k - 1)
    tris = np.concatenate([np.stack([i, i + 1, k + i], 1), np.stack([i + 1, k + i + 1, k + i], 1)])
    return pts, _face_plus_z(tris, pts)


def _sphere(c, r, n_lat=16, n_lon=28, squash=(1.0, 1.0, 1.0)):
    th = np.linspace(0, np.pi, n_lat + 1)
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    pts = [[0, 1, 0]]
    for t in th[1:-1]:
        for f in ph:
            pts.append([np.sin(t) * np.sin(f), np.cos(t), np.sin(t) * np.cos(f)])
    pts.append([0, -1, 0])
    pts = np.array(pts)
    tris = [[0, 1 + (j + 1) % n_lon, 1 + j] for j in range(n_lon)]
    for i in range(n_lat - 2):
        a, b = 1 + i * n_lon, 1 + (i + 1) * n_lon
        for j in range(n_lon):
            j2 = (j + 1) % n_lon
            tris += [[a + j, a + j2, b + j], [a + j2, b + j2, b + j]]
    last, bot = 1 + (n_lat - 2) * n_lon, len(pts) - 1
    tris += [[last + j, last + (j + 1) % n_lon, bot] for j in range(n_lon)]
    tris = np.array(tris)
    n = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    inward = np.einsum("ij,ij->i", n, pts[tris].mean(1)) < 0
    tris[inward] = tris[inward][:, ::-1]
    return pts * r * np.asarray(squash) + c, tris


def _cone(base_c, axis, height, radius, n=20):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    u = np.cross(axis, [0, 0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = base_c + radius * (np.cos(a)[:, None] * u + 0.6 * np.sin(a)[:, None] * v)
    pts = np.vstack([ring, base_c + axis * height, base_c])
    tip, bc = n, n + 1
    tris = [[j, (j + 1) % n, tip] for j in range(n)] + [[(j + 1) % n, j, bc] for j in range(n)]
    tris = np.array(tris)
    c = pts.mean(0)
    nn = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    inward = np.einsum("ij,ij->i", nn, pts[tris].mean(1) - c) < 0
    tris[inward] = tris[inward][:, ::-1]
    return pts, tris


def _skin_z(p, xy):
    """Z of the frontmost skin vertex within a small XY radius of each (k, 2) point."""
    from scipy.spatial import cKDTree

    tree = cKDTree(p[:, :2])
    out = []
    for q in xy:
        d, j = tree.query(q, k=24)
        out.append(p[j, 2].max())
    return np.array(out)


# ----------------------------------------------------------------------------- recipes
def _warp(base, eyes, nose, nose_z, mouth, chin, head, bridge=False, muzzle=0.0):
    p = base["points"].copy()
    er, el = base["eye_r"], base["eye_l"]
    eye = float(np.linalg.norm(er - el))
    for c in (er, el):
        p = _scale(p, c, 0.62 * eye, eyes)
    nb = base["nose"] - [0, 0, 0.25 * eye]
    p = _scale(p, nb, 0.62 * eye, (nose, nose, nose_z))
    if bridge:
        c = 0.5 * (er + el)
        c[2] = max(er[2], el[2])
        p = _scale(p, c + [0, -0.15 * eye, 0], 0.5 * eye, (1.0, 1.0, 0.2))
    if muzzle:
        c = 0.5 * (base["nose"] + base["mouth"])
        d = np.linalg.norm((p - c)[:, :2], axis=1)
        front = p[:, 2] > c[2] - 0.6 * eye
        p[:, 2] += muzzle * eye * _smoothstep((0.75 * eye - d) / (0.4 * eye)) * front
    p = _scale(p, base["mouth"], 0.85 * eye, (mouth, 1.0, 1.0))
    p = _scale(p, base["chin"] + [0, 0.4 * eye, 0], 0.95 * eye, (1.0, chin, 1.0))
    brow_y = max(er[1], el[1]) + 0.45 * eye
    c = np.array([0.0, brow_y, 0.5 * (er[2] + el[2]) - 1.1 * eye])
    w = _smoothstep((p[:, 1] - brow_y) / (0.8 * eye))
    return c + (p - c) * (1.0 + (head - 1.0) * w)[:, None]


#: each style's warp (:func:`_warp`'s parameters): eyes (x, y, z), nose, nose depth, mouth
#: width, chin height, cranium, nose bridge flattened, muzzle pushed forward
STYLES = {"anime": dict(eyes=(1.6, 2.1, 1.2), nose=0.35, nose_z=0.2, mouth=0.7, chin=0.65,
                        head=1.15),
          "animal": dict(eyes=(1.5, 1.9, 1.2), nose=0.5, nose_z=0.3, mouth=1.6, chin=0.7,
                         head=1.2, bridge=True, muzzle=0.25)}


def warp_points(base, style: str, points=None):
    """The style's smooth warp of ``points`` (n, 3) (default: the base face's own points), set
    by the base face's rest landmarks: ``warp_points(base, s, rest + offsets) - warp_points(base,
    s)`` is a rig shape of the warped character (lids that meet still meet)."""
    b = base if points is None else dict(base, points=np.asarray(points, np.float64))
    return _warp(b, **STYLES[style])


def _centres(p, truth):
    return p[truth["eye_right"]].mean(0), p[truth["eye_left"]].mean(0), p[truth["mouth"]].mean(0)


def anime(base):
    """-> (skin points, skin tris, {part name: (points, tris)})."""
    p = warp_points(base, "anime")
    er, el, _ = _centres(p, base["truth"])
    eye = float(np.linalg.norm(er - el))
    tris = base["tris"]
    # open at the back: skin behind the ears' plane and above the chin removed
    tc = p[tris].mean(axis=1)
    cut = 0.5 * (er[2] + el[2]) - 1.0 * eye
    tris = tris[~((tc[:, 2] < cut) & (tc[:, 1] > base["chin"][1]))]
    loops = boundary_loops(tris)
    parts = {}
    for side, c in (("R", er), ("L", el)):
        loop = nearest_loop(loops, p, c, eye)
        outline = p[loop] if loop is not None else _ellipse(c, 0.25 * eye, 0.2 * eye)
        oc = outline.mean(0)
        ew = float(np.ptp(outline[:, 0]))
        eh = float(np.ptp(outline[:, 1]))
        back = -0.06 * eye
        white = oc + (outline - oc) * 1.15
        white[:, 2] = np.minimum(white[:, 2], oc[2]) + back
        parts[f"EyeWhite{side}"] = _rings(white, oc + [0, 0, back],
                                          lambda s: 0.05 * eye * (1 - s * s))
        ic = oc + [0, -0.05 * eh, 0]
        ic[2] = oc[2] + back + 0.02 * eye
        iris = _ellipse(ic, 0.3 * ew, min(0.42 * ew, 0.48 * eh))
        parts[f"Iris{side}"] = _rings(iris, ic, lambda s: 0.04 * eye * (1 - s * s))
        for k, (dx, dy, r) in enumerate(((-0.12, 0.15, 0.07), (0.1, -0.12, 0.035))):
            hc = ic + [dx * ew, dy * eh, 0]
            hc[2] = oc[2] + back + 0.08 * eye
            parts[f"Highlight{side}{k}"] = _rings(_ellipse(hc, r * ew, r * ew, 12), hc,
                                                  lambda s: 0.0, 2)
        # lash line: the upper half of the outline, corner to corner, with a wing
        ang = np.arctan2(outline[:, 1] - oc[1], outline[:, 0] - oc[0])
        upper = outline[(ang > 0.05) & (ang < np.pi - 0.05)]
        upper = upper[np.argsort(upper[:, 0])]
        outer_x = np.sign(oc[0]) * (abs(oc[0]) + 0.62 * ew)
        wing = np.array([[outer_x, oc[1] + 0.25 * eh, upper[:, 2].min()]])
        curve = np.vstack([upper, wing]) if oc[0] > 0 else np.vstack([wing, upper])
        hw = 0.035 * eye * np.sin(np.linspace(0.2, np.pi - 0.2, len(curve))) ** 0.3
        parts[f"Lashes{side}"] = _ribbon(curve, hw, 0.03 * eye)
        # brow: an arc above the enlarged eye, floating in front of the skin
        bx = oc[0] + np.linspace(-0.55, 0.55, 16) * ew
        by = outline[:, 1].max() + 0.2 * eye + 0.06 * eye * np.cos(np.linspace(-1.2, 1.2, 16))
        bz = _skin_z(p, np.stack([bx, by], 1)) + 0.03 * eye
        parts[f"Brow{side}"] = _ribbon(np.stack([bx, by, bz], 1),
                                       0.03 * eye * np.sin(np.linspace(0.3, np.pi - 0.3, 16)),
                                       0.0)
    if base["mouth_inner"] is not None:
        mp, mt = base["mouth_inner"]
        parts["MouthInterior"] = (mp, mt)  # ICT: not warped; lies behind the small mouth
    return p, tris, parts


def animal(base):
    p = warp_points(base, "animal")
    er, el, mo = _centres(p, base["truth"])
    eye = float(np.linalg.norm(er - el))
    tris = base["tris"]
    loops = boundary_loops(tris)
    extra_pts, extra_tris = [], []
    n = len(p)
    for c in (er, el, mo):  # close the eye and mouth holes: fans welded into the skin
        loop = nearest_loop(loops, p, c, eye)
        if loop is None:
            continue
        cp, ft = _fan_cap(loop, p)
        ft[:, 2] = n + len(extra_pts)
        extra_pts.append(cp - [0, 0, 0.02 * eye])
        extra_tris.append(ft)
    skin_p = np.vstack([p] + [q[None] for q in extra_pts]) if extra_pts else p
    skin_t = np.concatenate([tris] + extra_tris) if extra_tris else tris
    parts = {}
    for side, c in (("R", er), ("L", el)):
        r = 0.3 * eye
        ball = c + [0, 0.02 * eye, -0.35 * r]
        parts[f"Eyeball{side}"] = _sphere(ball, r)
        pc = ball + [0.1 * r * np.sign(-c[0]), -0.05 * r, 0.97 * r]
        pupil = _ellipse(pc, 0.38 * r, 0.45 * r)
        parts[f"Pupil{side}"] = _rings(pupil, pc, lambda s: 0.08 * r * (1 - s * s), 3)
    tip = p[np.argmax(np.where(np.linalg.norm(p[:, :2] - 0.5 * (0.5 * (er + el) + mo)[:2],
                                              axis=1) < 0.4 * eye, p[:, 2], -np.inf))]
    parts["Nose"] = _sphere(tip + [0, 0, -0.02 * eye], 0.14 * eye, squash=(1.0, 0.7, 0.8))
    top = p[:, 1].max()
    for side, s in (("R", -1.0), ("L", 1.0)):
        near = np.flatnonzero(np.abs(p[:, 0] - s * 0.55 * eye) < 0.1 * eye)
        y = p[near, 1].max() if len(near) else top
        bc = np.array([s * 0.55 * eye, y - 0.12 * eye, p[near[np.argmax(p[near, 1])], 2]
                       if len(near) else 0.0])
        parts[f"Ear{side}"] = _cone(bc, (s * 0.45, 1.0, 0.0), 0.75 * eye, 0.3 * eye)
    return skin_p, skin_t, parts


# ----------------------------------------------------------------------------- writing
def build(name: str):
    """-> (skin points, skin tris, parts, truth dict of lists, metres per unit)."""
    style, src = name.split("-")
    base = ict_base(500_000 if style == "anime" else 500_001) if src == "ict" else mh_base()
    skin_p, skin_t, parts = (anime if style == "anime" else animal)(base)
    truth = {k: [int(x) for x in v] for k, v in base["truth"].items()}
    if base["ids68"] is not None:
        truth["ids68"] = [int(x) for x in base["ids68"]]
    return skin_p, skin_t, parts, truth, base["mpu"]


def write_face(path: Path, skin_p, skin_t, parts, mpu: float, one_mesh: bool = False,
               subsets: bool = False) -> list:
    """``path``: a Y-up stage whose default prim ``Xform "Face"`` holds ``Mesh "Skin"`` (every
    point kept, so its ids stay the truth's) and then the ``parts`` in name order (each with
    its used points only); ``one_mesh``: the parts are pieces of the Skin mesh instead, after
    its own points, with no names (a face exported as one mesh), or with ``subsets`` named
    after them in a face GeomSubset each (``materialBind``, as a material per part). Returns
    [(part name, points (k, 3) as written)] in that order."""
    from pxr import Gf, Usd, UsdGeom, Vt

    written, meshes = [], []
    for pname, (pp, tt) in [("Skin", (skin_p, skin_t))] + sorted(parts.items()):
        used = np.unique(tt)
        remap = -np.ones(len(pp), np.int64)
        remap[used] = np.arange(len(used))
        if pname == "Skin":  # keep the Skin's ids (the truth) even where the back was cut
            used, remap = np.arange(len(pp)), np.arange(len(pp))
        written.append((pname, pp[used]))
        meshes.append((pname, pp[used], remap[tt]))
    groups = []
    if one_mesh:
        starts = np.cumsum([0] + [len(q) for _, q, _ in meshes[:-1]])
        face_starts = np.cumsum([0] + [len(t) for _, _, t in meshes])
        groups = [(name, np.arange(face_starts[k], face_starts[k + 1]))
                  for k, (name, _, _) in enumerate(meshes)] if subsets else []
        meshes = [("Skin", np.vstack([q for _, q, _ in meshes]),
                   np.vstack([t + s0 for (_, _, t), s0 in zip(meshes, starts)]))]
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    root = UsdGeom.Xform.Define(stage, "/Face")
    stage.SetDefaultPrim(root.GetPrim())
    for pname, q, tt in meshes:
        mesh = UsdGeom.Mesh.Define(stage, f"/Face/{pname}")
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(q.astype(np.float32)))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(tt), 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(tt.ravel().astype(np.int32)))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*q.min(0).tolist()),
                                             Gf.Vec3f(*q.max(0).tolist())]))
        for name, faces in groups:
            UsdGeom.Subset.CreateGeomSubset(mesh, name, UsdGeom.Tokens.face,
                                            Vt.IntArray.FromNumpy(faces.astype(np.int32)),
                                            "materialBind", UsdGeom.Tokens.partition)
        if groups:
            UsdGeom.Subset.SetFamilyType(mesh, "materialBind", UsdGeom.Tokens.partition)
    stage.GetRootLayer().Export(str(path))
    return written


def write(outdir: Path, name: str) -> Path:
    skin_p, skin_t, parts, truth, mpu = build(name)
    outdir.mkdir(parents=True, exist_ok=True)
    path = outdir / f"{name}.usda"
    write_face(path, skin_p, skin_t, parts, mpu)
    (outdir / f"{name}.shot.usda").write_text(SHOT.format(
        source=(REPO / "examples" / "demo" / "source_head.usdc").resolve(), target=path.resolve()))
    (outdir / f"{name}.truth.json").write_text(json.dumps(
        dict(truth, skin="/Face/Skin", note="vertex ids into /Face/Skin points"), indent=1))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("outdir")
    ap.add_argument("--only", choices=CHARACTERS, action="append")
    a = ap.parse_args(argv)
    for name in a.only or CHARACTERS:
        print(write(Path(a.outdir), name))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
