"""Expressions on characters from outside ICT: lids, lips, likeness, per character and variant.

The shipped ICT head (57 shapes) is the source; each target is a character with its own rig:

* ``makehuman``: ../shared/data/makehuman-faceunits (its own 52-shape ARKit rig and lid/lip
  contact pairs);
* stylized variants of MakeHuman and of the ICT head made here by smooth warps of the neutral
  *and of every rig shape* (``W(P + O) - W(P)``), so the truth is known: the warped rig's blink
  still closes, its jawOpen + mouthClose still seals: ``eyes1.5`` / ``eyes2`` / ``eyes0.7``
  (the eye regions scaled about the eye centres), ``mouth1.3`` / ``mouth0.75`` (the mouth
  widened / narrowed),
  ``long`` / ``short`` (the face below the eyes stretched ×1.25 / ×0.8 in height);
* ``mh-parted`` / ``mh-partedN``: MakeHuman modelled with its mouth a little open, as many
  neutrals are (:func:`parted_variant`: the rest is its rig's jawOpen at 0.15 / N %, jawOpen
  opens the rest of the way, so the rig's jawOpen + mouthClose is its sealed pose as before);
  ``mh-sleepy`` / ``mh-sleepyN`` the same with both blinks at 0.3 / N % (lids half shut at
  rest: a blink closes the rest of the way), ``mh-wide`` / ``mh-wideN`` with both eyeWides
  (a startled neutral); ``mh-parted-mask`` the coarse mask (below) of ``mh-parted``;
* ``mh-denseN``: MakeHuman with its skin midpoint-subdivided N times (:func:`dense_variant`:
  the same surface, rig and pairs at 4^N the density; ``mh-dense3`` is 545k triangles);
* ``mask``: a coarse face mask of MakeHuman / the ICT head, as another studio's face rig may
  come (skin only, cut in front of the ears with the eye and mouth holes, ~1,200 vertices,
  metres, Z up, turned 20°), its rig sampled on the new vertices and its pairs found again
  from its own blink and jawOpen + mouthClose (:func:`mask_variant`);
* ``scan``: a raw front scan of MakeHuman / the ICT head (:func:`scan_variant`): what a
  structured-light or single-view photogrammetry scanner gives: one sheet of the surfaces the
  camera sees (skin, eyeballs and teeth fused: no lid or lip opening), a regular grid of
  ~50k vertices with 0.03 mm of depth noise, cut where the depth jumps, millimetres, Z up,
  turned 25° (``scanN``: N degrees); its rig sampled at the scan points, its pairs found again
  from its own blink (lids) and jawOpen + mouthClose (lips);
* ``mh-cutN`` / ``ict-cutN``: the scan cut wherever its depth jumps by 2.5 pixels (cracks along
  the nose, the lids and the lips, ragged sides, as scanners leave them), turned N degrees;
* ``mh-lashes``: MakeHuman with an eyelash strip on each upper lid, a prim each
  (:func:`lashes_variant`; the column "lashes / lid": how far they move in the blink against
  the lid, 1 = with it);
* ``mh-maya`` / ``mh-houdini``: MakeHuman as those DCCs write it (:func:`dcc_variant`:
  centimetres, a group with pivots, rotateXYZ and scale, catmullClark, face-varying normals,
  an indexed st, ``_GEO`` names, a proxy-purpose copy of the skin and an invisible helper /
  metres, clockwise polygons (``leftHanded``), a matrix transform, ``N`` and ``Cd`` primvars;
  ``mh-unreal``: centimetres, Z up, looking down +X, a ``st0`` primvar); ``mh-pitchN`` /
  ``mh-rollN`` / ``mh-yawN``: MakeHuman turned N degrees about its centre (looking down for a
  positive pitch, its head tilted, turned);
* ``mh-glasses`` / ``mh-rims``: MakeHuman wearing glasses (:func:`glasses_variant`: closed
  lenses in rims, or the rims alone, a prim of their own touching nothing of the face);
* ``mh-anime``: the VRoid-like anime head of ``examples/stylized/make_stylized.py`` made from
  MakeHuman *with its rig* (:func:`stylized_variant`: eyes x1.6 wide and x2.1 tall, nose x0.35,
  mouth x0.7, short chin, skin open at the back, eye-white shells, irises, highlights, lash
  lines and brows as meshes of their own); ``ict-anime`` the same from the ICT model's mean
  face: its Face piece's eye and mouth holes are cut at the back of the lids and lips (the
  sockets' rims, where the eye and mouth bags begin), and its warped blink leaves them a slit
  apart mid-lid, so its rig's lid pairs lie at the corners only; ``mh-anime1`` the same head
  as one mesh, its parts unnamed pieces of the Skin (a face exported as one mesh),
  ``mh-anime1s`` with a face GeomSubset per part named after it (a material per part);

Every case is scored by ``/work/shared/tools/char_case.py`` (blink closure at the rig's lid pairs,
1 = as closed as the rig's own blink; lid gap excess over the rig's closed gap; lip gap after
jawOpen + mouthClose over the rig's; median cosine of the displacement fields against the rig's
shapes) plus, from the same output, the deepest crossing (upper margin below the lower one along
the rest direction of the rig's pairs) in eyeBlink and in jawOpen + mouthClose (and the rig's own
blink measured alike: real lids overlap when they close), the worst self-check of the
report and the seal pairs it reports (``targets/.../seals``: detected pair, mode, status),
and for characters with upper and lower teeth pieces (MakeHuman and its variants) how those
move (:func:`teeth`: the upper teeth's largest motion, the jaws' largest Kabsch residual, the
lower teeth's jawOpen travel against the rig's, how far the tongue turns in jawOpen).
The ICT head's contact pairs are found from its own rig (vertices its
blink / jawOpen + mouthClose bring within 1 mm of a vertex that was > 3 mm away).

usage: python tests/bench/characters.py [--cases makehuman,mh-eyes1.5,...] [--out DIR]
       [--options key=value ...] [--facedt COMMAND] [--timing]
``--facedt``: the facedt-usd command to score (another checkout's, for a before / after).
``--timing`` runs the MakeHuman case twice in-process (``transfer.contact_weight`` 0 and the
default) and prints the transfer stage's cost with and without the contact rows.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))  # examples.ictdata (decimation and surface sampling)
DATA = Path(os.environ.get("FACEDT_SHARED_DATA", REPO.parent / "shared" / "data")).resolve()
TOOL = (DATA.parent / "tools" / "char_case.py").resolve()
FACEDT = str(Path(sys.executable).with_name("facedt-usd"))
MH = DATA / "makehuman-faceunits"
ICT = DATA / "blender-export" / "ict_head_57_shapekeys.usdc"

WARPS = {"eyes1.5": ("eyes", 1.5), "eyes2": ("eyes", 2.0), "eyes0.7": ("eyes", 0.7),
         "mouth1.3": ("mouth", 1.3),
         "mouth0.75": ("mouth", 0.75), "long": ("face", 1.25), "short": ("face", 0.8),
         # asymmetric faces: one eye 1.4x (the first of _centres' pair), the mouth pushed
         # sideways by 0.15 of its width (a crooked, stylized or scarred character)
         "eyeone1.4": ("eye1", 1.4), "crooked": ("crooked", 0.15)}


# --------------------------------------------------------------------------- characters


def load_mh():
    """MakeHuman as (neutral stage path, names, rest (n, 3), offsets (s, n, 3) over all the
    face's points, skin mask, metres per unit, contacts)."""
    z = np.load(MH / "shapes.npz", allow_pickle=True)
    con = json.load(open(MH / "contacts.json"))
    return dict(stage=str(MH / "neutral.usda"), names=[str(n) for n in z["names"]],
                points=z["points"].astype(np.float64), offsets=z["offsets"].astype(np.float64),
                skin_mask=z["skin_mask"], mpu=float(z["meters_per_unit"]), contacts=con,
                pieces={k: z[k] for k in ("piece_names", "piece_start")})


def _pairs(rest, closed, moving, far, near, allowed, upper_axis=1):
    """Vertex pairs (upper, lower): ``i`` moving, its nearest ``allowed`` vertex in ``closed``
    within ``near`` and more than ``far`` away at rest; the upper one is the higher at rest."""
    from scipy.spatial import cKDTree

    ids = np.flatnonzero(moving)
    pool = np.flatnonzero(allowed)
    d, j = cKDTree(closed[pool]).query(closed[ids], k=48)
    j = pool[j]
    out = set()
    for i, dd, jj in zip(ids, d, j):
        for a, b in zip(dd, jj):
            if b != i and a < near and np.linalg.norm(rest[b] - rest[i]) > far:
                u, lo = (i, b) if rest[i, upper_axis] > rest[b, upper_axis] else (b, i)
                out.add((int(u), int(lo)))
                break
    return sorted(out)


def load_ict():
    """The ICT head (one mesh, all pieces), centimetres, Y up, with its own rig and pairs."""
    from pxr import Usd, UsdGeom, UsdSkel

    st = Usd.Stage.Open(str(ICT))
    mesh = next(p for p in st.Traverse() if p.IsA(UsdGeom.Mesh))
    m = UsdGeom.Mesh(mesh)
    pts = np.array(m.GetPointsAttr().Get(), np.float64)
    # the export's points are Y-up centimetres under a Z-up transform (metersPerUnit 1): the
    # variants keep the points as they are and declare centimetres, Y up
    names, offs = [], []
    for p in st.Traverse():
        if p.IsA(UsdSkel.BlendShape):
            bs = UsdSkel.BlendShape(p)
            o = np.array(bs.GetOffsetsAttr().Get(), np.float64)
            idx = bs.GetPointIndicesAttr().Get()
            full = np.zeros_like(pts)
            if idx is not None and len(idx):
                full[np.array(idx)] = o
            else:
                full[:] = o
            names.append(p.GetName())
            offs.append(full)
    rest = pts
    offs = np.array(offs)
    idx = {n: i for i, n in enumerate(names)}
    counts = np.array(m.GetFaceVertexCountsAttr().Get())
    indices = np.array(m.GetFaceVertexIndicesAttr().Get())
    from facedt_usd.mesh import FaceMesh

    comp = FaceMesh(rest, counts, indices).components
    skin = comp == np.bincount(comp).argmax()  # the pairs are on the skin, not on shells
    con = {}
    for eye, shape in (("eye_left", "eyeBlink_L"), ("eye_right", "eyeBlink_R")):
        o = offs[idx[shape]]
        pr = _pairs(rest, rest + o, skin & (np.linalg.norm(o, axis=1) > 0.2), 0.3, 0.1, skin)
        con[eye] = {"pairs_upper_lower": pr, "closing_shape": shape}
    o = offs[idx["jawOpen"]] + offs[idx["mouthClose"]]
    open_ = rest + offs[idx["jawOpen"]]
    moving = skin & (np.linalg.norm(offs[idx["jawOpen"]], axis=1) > 0.3)
    cand = _pairs(rest, rest + o, moving, -1.0, 0.1, skin)
    con["lips"] = {"pairs_upper_lower": [
        (u, lo) for u, lo in cand if np.linalg.norm(open_[u] - open_[lo]) > 1.0]}
    return dict(stage=None, names=names, points=rest, offsets=offs,
                skin_mask=np.ones(len(rest), bool), mpu=0.01, contacts=con,
                topology=(counts, indices))


# --------------------------------------------------------------------------- warps


def _centres(ch):
    p, con = ch["points"][ch["skin_mask"]], ch["contacts"]
    eyes = [p[np.array(con[e]["pairs_upper_lower"]).ravel()].mean(0)
            for e in ("eye_left", "eye_right")]
    lips = p[np.array(con["lips"]["pairs_upper_lower"]).ravel()]
    return eyes, lips.mean(0), float(np.ptp(lips[:, 0]))


def warp_fn(ch, kind, k):
    """Smooth injective warp (n, 3) -> (n, 3) in the character's local frame (X across, Y up)."""
    eyes, mouth, mw = _centres(ch)
    iod = float(np.linalg.norm(eyes[0] - eyes[1]))
    if kind in ("eyes", "eye1"):
        r = 0.35 * iod
        which = eyes if kind == "eyes" else eyes[:1]

        def w(p):
            out = p.copy()
            for c in which:
                d = p - c
                out += (k - 1.0) * d * np.exp(-(d * d).sum(-1, keepdims=True) / r ** 2)
            return out
    elif kind == "crooked":
        r = 0.6 * mw

        def w(p):
            d = p - mouth
            out = p.copy()
            out[..., 0] += k * mw * np.exp(-(d * d).sum(-1) / r ** 2)
            return out
    elif kind == "mouth":
        r = 0.6 * mw

        def w(p):
            d = p - mouth
            out = p.copy()
            out[..., 0] += (k - 1.0) * d[..., 0] * np.exp(-(d * d).sum(-1) / r ** 2)
            return out
    else:
        y0, s = float(np.mean([e[1] for e in eyes])), 0.15 * iod

        def w(p):
            t = p[..., 1] - y0
            out = p.copy()
            out[..., 1] += (k - 1.0) * (-s * np.logaddexp(0.0, -t / s))
            return out
    return w


def variant(ch, kind, k, folder):
    """Write the warped character as a char_case folder (neutral.usda, shapes.npz,
    contacts.json)."""
    w = warp_fn(ch, kind, k)
    rest = ch["points"]
    new = w(rest)
    offs = np.array([w(rest + o) - new for o in ch["offsets"]])
    return write_variant(ch, new, offs, folder)


def parted_character(ch, weight=0.15, shapes=("jawopen",)):
    """The character modelled with its mouth a little open, as many neutrals are: the rest is
    the rig's jawOpen at ``weight``, and jawOpen opens the rest of the way (``1 - weight``), so
    the rig's jawOpen + mouthClose is the same sealed pose as before and every other shape the
    same offsets. ``shapes``: other shapes so put into the rest (both blinks: a sleepy
    neutral, whose blinks close the rest of the way). Returns the character dict."""
    idx = {n.lower(): i for i, n in enumerate(ch["names"])}
    new = ch["points"].copy()
    offs = ch["offsets"].copy()
    for name in shapes:
        j = idx[name]
        new += weight * ch["offsets"][j]
        offs[j] = (1.0 - weight) * ch["offsets"][j]
    return {**ch, "points": new, "offsets": offs}


def parted_variant(ch, folder, weight=0.15, shapes=("jawopen",)):
    """:func:`parted_character` written as a char_case folder."""
    p = parted_character(ch, weight, shapes)
    return write_variant(ch, p["points"], p["offsets"], folder)


def write_variant(ch, new, offs, folder):
    """Write a character's new rest ``new`` (n, 3) and rig ``offs`` (s, n, 3) as a char_case
    folder (neutral.usda, shapes.npz, contacts.json)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "neutral.usda")
    if ch["stage"] is not None:  # MakeHuman: same prims, warped points (in order of the npz)
        st = Usd.Stage.Open(ch["stage"]).Flatten()
        stage = Usd.Stage.Open(st)
        start = 0
        for prim in stage.Traverse():
            if prim.IsA(UsdGeom.Mesh):
                attr = UsdGeom.Mesh(prim).GetPointsAttr()
                n = len(attr.Get())
                attr.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, q)) for q in new[start:start + n]]))
                start += n
        assert start == len(new), (start, len(new))
        stage.GetRootLayer().Export(path)
    else:
        layer = Sdf.Layer.CreateNew(path)
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, ch["mpu"])
        face = UsdGeom.Xform.Define(stage, "/Face")
        stage.SetDefaultPrim(face.GetPrim())
        m = UsdGeom.Mesh.Define(stage, "/Face/Skin")
        m.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, q)) for q in new]))
        m.GetFaceVertexCountsAttr().Set(Vt.IntArray([int(x) for x in ch["topology"][0]]))
        m.GetFaceVertexIndicesAttr().Set(Vt.IntArray([int(x) for x in ch["topology"][1]]))
        stage.GetRootLayer().Save()
    np.savez(os.path.join(folder, "shapes.npz"), names=np.array(ch["names"]), offsets=offs,
             points=new, skin_mask=ch["skin_mask"], meters_per_unit=ch["mpu"],
             **ch.get("pieces", {}))
    json.dump(_contacts(ch, new, offs), open(os.path.join(folder, "contacts.json"), "w"))
    return folder


def dense_variant(folder, levels):
    """MakeHuman with its Skin mesh midpoint-subdivided ``levels`` times (every triangle into
    four; the new vertices appended, their rig offsets the mean of their edge's ends), as a
    char_case folder: the same surface, rig and contact pairs (the original vertices keep
    their ids) at 4^levels the density, as a scanned or subdivided head may come."""
    from pxr import Usd, UsdGeom, Vt

    from tests.bench.scale import subdivide

    os.makedirs(folder, exist_ok=True)
    Usd.Stage.Open(str(MH / "neutral.usda")).Flatten().Export(os.path.join(folder, "neutral.usda"))
    stage = Usd.Stage.Open(os.path.join(folder, "neutral.usda"))
    skin = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and p.GetName() == "Skin")
    mesh = UsdGeom.Mesh(skin)
    pts = np.array(mesh.GetPointsAttr().Get(), np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    idx = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    tris = np.array([(idx[o], idx[o + k], idx[o + k + 1]) for o, c in zip(starts, counts)
                     for k in range(1, c - 1)], np.int64)
    z = np.load(MH / "shapes.npz", allow_pickle=True)
    mask = z["skin_mask"]
    offs = z["offsets"].astype(np.float64)
    skin_offs = offs[:, mask]
    for _ in range(levels):
        edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), 1)
        uniq = np.unique(edges, axis=0)
        pts, tris = subdivide(pts, tris)
        skin_offs = np.concatenate([skin_offs, skin_offs[:, uniq].mean(axis=2)], axis=1)
    for attr in skin.GetAttributes():  # face-varying primvars no longer match
        if attr.GetName().startswith("primvars:") or attr.GetName() == "normals":
            skin.RemoveProperty(attr.GetName())
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(tris), 3, np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(tris.ravel().astype(np.int32)))
    stage.GetRootLayer().Save()
    n_old = int(mask.sum())
    np.savez(os.path.join(folder, "shapes.npz"), names=z["names"],
             offsets=np.concatenate([offs, skin_offs[:, n_old:]], axis=1),
             points=np.vstack([z["points"], pts[n_old:]]),
             skin_mask=np.r_[mask, np.ones(len(pts) - n_old, bool)],
             meters_per_unit=z["meters_per_unit"])
    shutil.copy(MH / "contacts.json", os.path.join(folder, "contacts.json"))
    return folder


def _ring(centre, axis_a, axis_b, radius, tube, n=48, m=10, squash=0.75):
    """A closed torus (a spectacle rim) round ``centre`` in the plane of the unit axes ``a``,
    ``b``: (points (n m, 3), quads (n m, 4))."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False),
                       np.linspace(0, 2 * np.pi, m, endpoint=False), indexing="ij")
    normal = np.cross(axis_a, axis_b)
    p = (centre + ((radius + tube * np.cos(v)) * np.cos(u))[..., None] * axis_a
         + ((squash * radius + tube * np.cos(v)) * np.sin(u))[..., None] * axis_b
         + (tube * np.sin(v))[..., None] * normal).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    q = np.stack([i * m + j, (i + 1) % n * m + j, (i + 1) % n * m + (j + 1) % m,
                  i * m + (j + 1) % m], -1).reshape(-1, 4)
    return p, q


def _lens_disc(centre, axis_a, axis_b, radius, half, n=48, squash=0.75):
    """A closed thin disc (a lens): (points (2n + 2, 3), faces (list of vertex lists))."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    normal = np.cross(axis_a, axis_b)
    ring = radius * (np.cos(a)[:, None] * axis_a + squash * np.sin(a)[:, None] * axis_b)
    p = np.vstack([centre + ring + half * normal, centre + ring - half * normal,
                   [centre + half * normal, centre - half * normal]])
    f = [[2 * n, j, (j + 1) % n] for j in range(n)]
    f += [[2 * n + 1, n + (j + 1) % n, n + j] for j in range(n)]
    return p, f + [[j, n + j, n + (j + 1) % n, (j + 1) % n] for j in range(n)]


def glasses_variant(folder, lenses=True):
    """MakeHuman wearing glasses: a ``Glasses`` prim beside its Skin (two rims and, with
    ``lenses``, two closed lenses 2.2 eyeball radii in front of the eyeballs' centres,
    touching nothing of the face), its rig and pairs its own (the skin is unchanged)."""
    from pxr import Usd, UsdGeom, Vt

    os.makedirs(folder, exist_ok=True)
    Usd.Stage.Open(str(MH / "neutral.usda")).Flatten().Export(os.path.join(folder, "neutral.usda"))
    stage = Usd.Stage.Open(os.path.join(folder, "neutral.usda"))
    eyes = {p.GetName(): np.array(UsdGeom.Mesh(p).GetPointsAttr().Get(), np.float64)
            for p in stage.Traverse() if p.GetName() in ("EyeLeft", "EyeRight")}
    c_l, c_r = eyes["EyeLeft"].mean(0), eyes["EyeRight"].mean(0)
    r_eye = float(np.ptp(eyes["EyeLeft"][:, 0]) / 2)
    across, up = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    parts = []
    for c in (c_l, c_r):
        front = c + [0.0, 0.0, 2.2 * r_eye]
        parts.append(_ring(front, across, up, 1.45 * r_eye, 0.11 * r_eye))
        if lenses:
            parts.append(_lens_disc(front, across, up, 1.45 * r_eye, 0.05 * r_eye))
    pts, counts, idx = [], [], []
    off = 0
    for p, f in parts:
        pts.append(p)
        for face in f:
            counts.append(len(face))
            idx.extend(int(k) + off for k in face)
        off += len(p)
    mesh = UsdGeom.Mesh.Define(stage, "/Face/Glasses")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.vstack(pts).astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(idx)
    stage.GetRootLayer().Save()
    for f in ("shapes.npz", "contacts.json"):
        shutil.copy(MH / f, os.path.join(folder, f))
    return folder


def beard_variant(folder, kind="full", copies=1):
    """MakeHuman with facial hair as hair cards, a prim of its own (``Beard`` or ``Moustache``):
    a quad 1.2 mm wide rooted 0.2 mm off the skin on every other skin vertex of the region,
    growing outward and down (``full``: 9 mm long, over the chin, the jaw and the lower cheeks
    up to the mouth corners' height, the lips' red and 0.15 of the mouth's width round it left
    bare; ``moustache``: 7 mm, between the nose and the upper lip, hanging over the upper lip's
    red), as a groom exported as cards is; ``copies`` > 1 (``mh-beardN``): N cards per root,
    each moved by its own 0.3 mm jitter (a dense groom, 154 × N cards). Its rig and pairs are
    MakeHuman's (the skin is unchanged)."""
    from pxr import Usd, UsdGeom, Vt

    from facedt_usd.mesh import FaceMesh

    os.makedirs(folder, exist_ok=True)
    Usd.Stage.Open(str(MH / "neutral.usda")).Flatten().Export(os.path.join(folder, "neutral.usda"))
    stage = Usd.Stage.Open(os.path.join(folder, "neutral.usda"))
    skin_mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin"))
    skin = np.array(skin_mesh.GetPointsAttr().Get(), np.float64)
    normals = FaceMesh(skin, np.array(skin_mesh.GetFaceVertexCountsAttr().Get()),
                       np.array(skin_mesh.GetFaceVertexIndicesAttr().Get())).vertex_normals()
    con = json.load(open(MH / "contacts.json"))
    mm = 1e-3 / float(UsdGeom.GetStageMetersPerUnit(stage))  # stage units per millimetre
    lips = skin[np.array(con["lips"]["pairs_upper_lower"]).ravel()]
    mouth, width = lips.mean(0), float(np.ptp(lips[:, 0]))
    top_lip = float(lips[:, 1].max())
    eyes_y = float(np.mean([skin[np.array(con[e]["pairs_upper_lower"]).ravel()][:, 1].mean()
                            for e in ("eye_left", "eye_right")]))
    nose_y = top_lip + 0.35 * (eyes_y - top_lip)
    front = normals[:, 2] > 0.2
    d_lips = np.min(np.linalg.norm(skin[:, None, :2] - lips[None, :, :2], axis=2), axis=1)
    if kind == "full":
        region = front & (skin[:, 1] < mouth[1]) & (d_lips > 0.15 * width) & \
            (np.abs(skin[:, 0] - mouth[0]) < 1.6 * width) & (skin[:, 1] > mouth[1] - 1.6 * width)
        length, name = 9.0, "Beard"
    else:
        region = front & (skin[:, 1] > top_lip) & (skin[:, 1] < nose_y) & \
            (np.abs(skin[:, 0] - mouth[0]) < 0.6 * width) & (d_lips > 0.02 * width)
        length, name = 7.0, "Moustache"
    roots = np.flatnonzero(region)[::2]
    pts = []
    for v in roots:
        n = normals[v]
        grow = 0.45 * n + np.array([0.0, -1.0, 0.0])
        grow /= np.linalg.norm(grow)
        side = np.cross(grow, n)
        side = side / max(np.linalg.norm(side), 1e-12) * 0.6 * mm
        base = skin[v] + 0.2 * mm * n
        tip = base + length * mm * grow
        pts += [base - side, base + side, tip + side, tip - side]
    cards = np.array(pts).reshape(-1, 4, 3)
    rng = np.random.default_rng(0)
    cards = np.concatenate([cards] + [cards + rng.normal(scale=0.3 * mm, size=(len(cards), 1, 3))
                                      for _ in range(copies - 1)])
    mesh = UsdGeom.Mesh.Define(stage, f"/Face/{name}")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(cards.reshape(-1, 3).astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr([4] * len(cards))
    mesh.CreateFaceVertexIndicesAttr(list(range(4 * len(cards))))
    mesh.CreateDoubleSidedAttr(True)
    stage.GetRootLayer().Save()
    for f in ("shapes.npz", "contacts.json"):
        shutil.copy(MH / f, os.path.join(folder, f))
    return folder


def lashes_variant(folder, gap_mm=0.3):
    """MakeHuman with an eyelash strip on each upper lid: a prim of its own per eye
    (``EyeLeftLashes`` / ``EyeRightLashes``), rooted ``gap_mm`` in front of the rig's upper lid
    pair vertices and reaching 2 mm up and 2.5 mm forward; its rig and pairs its own (the
    strips are not in the rig: :func:`lashes` measures how they follow the lids)."""
    from pxr import Usd, UsdGeom, Vt

    os.makedirs(folder, exist_ok=True)
    Usd.Stage.Open(str(MH / "neutral.usda")).Flatten().Export(os.path.join(folder, "neutral.usda"))
    stage = Usd.Stage.Open(os.path.join(folder, "neutral.usda"))
    skin = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin")).GetPointsAttr().Get(),
                    np.float64)
    con = json.load(open(MH / "contacts.json"))
    mm = 1e-3 / float(UsdGeom.GetStageMetersPerUnit(stage))  # stage units per millimetre
    for side, name in (("eye_left", "EyeLeftLashes"), ("eye_right", "EyeRightLashes")):
        up = skin[np.array(con[side]["pairs_upper_lower"])[:, 0]]
        root = up[np.argsort(up[:, 0])] + [0.0, 0.0, gap_mm * mm]
        tip = root + [0.0, 2.0 * mm, 2.5 * mm]
        n = len(root)
        mesh = UsdGeom.Mesh.Define(stage, f"/Face/{name}")
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.vstack([root, tip]).astype(np.float32)))
        mesh.CreateFaceVertexCountsAttr([4] * (n - 1))
        mesh.CreateFaceVertexIndicesAttr([int(k) for i in range(n - 1)
                                          for k in (i, i + 1, n + i + 1, n + i)])
    stage.GetRootLayer().Save()
    for f in ("shapes.npz", "contacts.json"):
        shutil.copy(MH / f, os.path.join(folder, f))
    return folder


DCC_FLAVOURS = {
    # Maya: centimetres, the head under a group with pivots, rotateXYZ and scale, smooth-mesh
    # preview (catmullClark), face-varying normals, an indexed st, `_GEO` names, a proxy-purpose
    # copy of the skin and an invisible helper
    "maya": dict(mpu=0.01, up="Y"),
    # Houdini: metres, polygons wound clockwise (`orientation = leftHanded`), one
    # `xformOp:transform` matrix, vertex normals and a constant `Cd` as primvars
    "houdini": dict(mpu=1.0, up="Y"),
    # Unreal: centimetres, Z up, the character looking down +X (its forward axis), turned by
    # the group's rotateXYZ, a texture set `st0`
    "unreal": dict(mpu=0.01, up="Z"),
    # MakeHuman as it is, its head turned about its centre by the group's rotateXYZ (a scan or
    # a rest pose looking down, a tilted head): cases ``mh-pitchN``, ``mh-rollN``, ``mh-yawN``
    "pose": dict(mpu=0.1, up="Y"),
}


# the body below MakeHuman's neck, rings (drop, half width, half depth) in neck-loop units:
# the loop's half width / depth scale; the drop in head heights (the skin's height)
_BUST = ((0.08, 1.0, 1.0), (0.2, 1.9, 1.25), (0.3, 3.2, 1.5), (0.45, 3.4, 1.7),
         (0.9, 3.0, 1.6), (1.3, 2.6, 1.45), (1.6, 2.8, 1.55))
_LEGS = ((2.6, 2.3, 1.25), (3.9, 2.0, 1.0))


#: the whole character's turn (rotateXYZ on the face's group, degrees) per case
BODY_TURNS = {"bodyx": (0.0, 90.0, 0.0),  # its face to +X
              "bodyz": (90.0, 0.0, 90.0)}  # standing along Z, its face to +X (Z up, in Y up)


def body_variant(folder, arms=False, rotate=None, src=None, separate=False):
    """MakeHuman's head on a body, one Skin mesh: the neck's open border extruded down into
    shoulders and a torso (``mh-bust``), and with legs and arms held out in a T (``mh-body``),
    as a full character's export writes its head. The face fills a fifth (a twelfth across the
    arms) of the front view. The rig's offsets are 0 on the body. ``rotate``: (x, y, z)
    degrees of a rotateXYZ on the face's group (:data:`BODY_TURNS`); ``src``: the stage to
    extend (default MakeHuman's neutral.usda; its rigged face.usda makes a source whose
    sparse blend shapes keep their point indices), written as ``folder``/neutral.usda.
    ``separate``: the body a Mesh of its own (``/Face/Body``, its neck border's vertices its
    own copies of the skin's), as exports that split a character into head and body write it
    (``mh-body2``); the skin is then MakeHuman's as it is."""
    from pxr import Gf, UsdGeom, Vt

    from facedt_usd.mesh import FaceMesh

    z = np.load(MH / "shapes.npz", allow_pickle=True)
    stage = _mh_stage(folder, src)
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin"))
    pts = np.array(skin.GetPointsAttr().Get(), np.float64)
    counts = list(skin.GetFaceVertexCountsAttr().Get())
    idx = list(skin.GetFaceVertexIndicesAttr().Get())
    n_old = len(counts)
    fm = FaceMesh(pts, np.array(counts), np.array(idx))
    loop = min(fm.boundary_loops, key=lambda lp: pts[lp, 1].mean())  # the neck's border
    # wound so that the quads below face out as the skin's faces do: the border's edges run
    # against the skin's polygon that holds them
    a, b = int(loop[0]), int(loop[1])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    if any(any(poly[i] == a and poly[(i + 1) % k] == b for i in range(k))
           for poly, k in ((idx[s:s + k], k) for s, k in zip(starts, counts))):
        loop = loop[::-1]
    c = pts[loop].mean(0)
    height = float(np.ptp(pts[:, 1]))
    rel = pts[loop] - c
    rings = _BUST + (_LEGS if arms else ())
    new_pts, prev = [], np.asarray(loop, np.int64)
    n0 = len(pts)
    for drop, sx, sz in rings:  # each ring level, the border's tilt flattened
        ring = c + rel * [sx, 0.2, sz] - [0.0, drop * height, 0.0]
        ids = n0 + sum(len(r) for r in new_pts) + np.arange(len(ring))
        new_pts.append(ring)
        for i in range(len(ring)):
            i1 = (i + 1) % len(ring)
            counts.append(4)
            idx += [int(prev[i]), int(prev[i1]), int(ids[i1]), int(ids[i])]
        prev = ids
    body = np.concatenate(new_pts)
    if arms:  # two tubes held out from the shoulders, each its own piece of the mesh
        n = 16
        half_w = float(np.ptp(pts[loop, 0])) / 2.0
        t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        r, y0 = 0.45 * half_w, c[1] - 0.27 * height
        for side in (-1.0, 1.0):
            base = n0 + len(body)
            tube = np.concatenate([np.stack([np.full(n, side * x), y0 + r * np.cos(t),
                                             c[2] + r * np.sin(t)], 1)
                                   for x in np.linspace(2.6 * half_w, 9.0 * half_w, 6)])
            for j in range(5):
                for i in range(n):
                    i1 = (i + 1) % n
                    q = [base + j * n + i, base + j * n + i1, base + (j + 1) * n + i1,
                         base + (j + 1) * n + i]
                    counts.append(4)
                    idx += q if side > 0 else q[::-1]
            body = np.concatenate([body, tube])
    if rotate is not None:
        UsdGeom.Xformable(stage.GetPrimAtPath("/Face")).AddRotateXYZOp().Set(Gf.Vec3f(*rotate))
    if separate:  # the body's polygons (those added) on a mesh of their own
        own = np.concatenate([pts[loop], body]).astype(np.float32)
        remap = np.full(n0 + len(body), -1, np.int64)
        remap[loop] = np.arange(len(loop))
        remap[n0:] = len(loop) + np.arange(len(body))
        start = int(np.sum(counts[:n_old]))
        out = UsdGeom.Mesh.Define(stage, "/Face/Body")
        out.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(own))
        out.CreateFaceVertexCountsAttr(Vt.IntArray(counts[n_old:]))
        out.CreateFaceVertexIndicesAttr(Vt.IntArray([int(remap[i]) for i in idx[start:]]))
        out.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        stage.GetRootLayer().Save()
        return _mh_rig(folder, "shapes.npz", "contacts.json")
    allp = np.concatenate([pts, body]).astype(np.float32)
    skin.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(allp))
    skin.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts))
    skin.GetFaceVertexIndicesAttr().Set(Vt.IntArray([int(i) for i in idx]))
    skin.GetExtentAttr().Set(Vt.Vec3fArray.FromNumpy(np.stack([allp.min(0), allp.max(0)])))
    stage.GetRootLayer().Save()
    nb = len(body)
    sm = np.asarray(z["skin_mask"], bool)
    at = int(np.flatnonzero(sm)[-1]) + 1  # the body's vertices right after the skin's
    extra = {}
    if "piece_names" in z:  # the pieces after the skin start later
        ps = np.array(z["piece_start"], np.int64)
        extra = dict(piece_names=z["piece_names"], piece_start=np.where(ps >= at, ps + nb, ps))
    np.savez(os.path.join(folder, "shapes.npz"), names=z["names"],
             offsets=np.insert(z["offsets"].astype(np.float64), [at] * nb, 0.0, axis=1),
             points=np.insert(z["points"].astype(np.float64), [at] * nb, body, axis=0),
             skin_mask=np.insert(sm, [at] * nb, True), meters_per_unit=z["meters_per_unit"],
             **extra)
    return _mh_rig(folder, "contacts.json")


def _mh_stage(folder, src=None):
    """A stage of ``folder``/neutral.usda, a copy of ``src`` (MakeHuman's neutral.usda when
    None), opened to be edited."""
    from pxr import Sdf, Usd

    os.makedirs(folder, exist_ok=True)
    dst = os.path.join(folder, "neutral.usda")
    Sdf.Layer.FindOrOpen(str(src or MH / "neutral.usda")).Export(dst)
    return Usd.Stage.Open(dst)


def _mh_rig(folder, *names):
    """``folder`` with MakeHuman's rig files ``names`` (shapes.npz, contacts.json) copied in."""
    for name in names:
        shutil.copy(MH / name, os.path.join(folder, name))
    return folder


#: (``mh-skinned-bind``) the row-vector turn from a Z-up space (face to -Y) to MakeHuman's
#: Y-up one (face to +Z), and the scale from millimetres to its decimetres
BIND_TURN = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
BIND_SCALE = 0.01


def skinned_variant(folder, bind_space=False):
    """MakeHuman rigged as a game or film character's head is (``mh-skinned``): the face's
    group a SkelRoot with a root / neck / head skeleton, every mesh skinned to the neck and
    the head (blended over 0.6 units below the head joint), and an animation that turns the
    head 20° about +Y over frames 1-24. The points, rig and pairs are MakeHuman's.

    ``bind_space`` (``mh-skinned-bind``): every mesh's points written in millimetres in a Z-up
    space, its ``geomBindTransform`` taking them back (:data:`BIND_SCALE` ·
    :data:`BIND_TURN`) and its prim transform the identity, as some game exports write a
    skinned mesh. UsdSkel draws the same face as ``mh-skinned``; the rig's points and offsets
    are written in the new space (``meters_per_unit`` 0.001), the pairs are the same."""
    from pxr import Gf, UsdGeom, UsdSkel, Vt

    stage = _mh_stage(folder)
    face = stage.GetPrimAtPath("/Face")
    face.SetTypeName("SkelRoot")
    skel = UsdSkel.Skeleton.Define(stage, "/Face/Rig")
    joints = Vt.TokenArray(["root", "root/neck", "root/neck/head"])
    skel.CreateJointsAttr(joints)

    def at(t):
        return Gf.Matrix4d(1.0).SetTranslateOnly(Gf.Vec3d(*t))

    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([at((0, 0, 0)), at((0, 5.7, 0.3)),
                                                    at((0, 6.5, 0.4))]))
    local = [(0.0, 0.0, 0.0), (0.0, 5.7, 0.3), (0.0, 0.8, 0.1)]
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([at(t) for t in local]))
    anim = UsdSkel.Animation.Define(stage, "/Face/Rig/Anim")
    anim.CreateJointsAttr(joints)
    anim.CreateTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*t) for t in local]))
    anim.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1.0)] * 3))
    for f in range(1, 25):
        turn = Gf.Rotation(Gf.Vec3d(0, 1, 0), 20.0 * np.sin(f / 24.0 * np.pi)).GetQuat()
        anim.CreateRotationsAttr().Set(Vt.QuatfArray([Gf.Quatf(1.0), Gf.Quatf(1.0),
                                                      Gf.Quatf(turn)]), float(f))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [anim.GetPath()])
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(24)
    for prim in face.GetChildren():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        p = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), np.float64)
        w = np.clip((p[:, 1] - 6.2) / 0.6, 0.0, 1.0)
        binding = UsdSkel.BindingAPI.Apply(prim)
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        binding.CreateJointIndicesPrimvar(False, 2).Set(
            Vt.IntArray(np.tile([2, 1], len(p)).tolist()))
        binding.CreateJointWeightsPrimvar(False, 2).Set(
            Vt.FloatArray.FromNumpy(np.stack([w, 1.0 - w], 1).astype(np.float32).ravel()))
        g = np.eye(4)
        if bind_space:
            g[:3, :3] = BIND_SCALE * BIND_TURN
            local = (p @ BIND_TURN.T / BIND_SCALE).astype(np.float32)
            UsdGeom.Mesh(prim).GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(local))
            UsdGeom.Mesh(prim).GetExtentAttr().Set(Vt.Vec3fArray.FromNumpy(
                np.stack([local.min(0), local.max(0)])))
        binding.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(*g.ravel().tolist()))
    stage.GetRootLayer().Save()
    if not bind_space:
        return _mh_rig(folder, "shapes.npz", "contacts.json")
    z = dict(np.load(MH / "shapes.npz", allow_pickle=True))
    to_local = BIND_TURN.T / BIND_SCALE
    z["points"] = z["points"].astype(np.float64) @ to_local
    z["offsets"] = z["offsets"].astype(np.float64) @ to_local
    z["meters_per_unit"] = np.asarray(float(z["meters_per_unit"]) * BIND_SCALE)
    np.savez(os.path.join(folder, "shapes.npz"), **z)
    return _mh_rig(folder, "contacts.json")


def _maya_name(name: str) -> str:
    """A piece's name as Maya's exports write it (``TeethLower`` -> ``teethLower_GEO``); the
    skin keeps its name (char_case reads ``Skin``)."""
    return name if name == "Skin" else name[0].lower() + name[1:] + "_GEO"


def dcc_variant(folder, flavour, rotate=(0.0, 0.0, 0.0)):
    """MakeHuman as another DCC writes it (:data:`DCC_FLAVOURS`): the same surfaces and rig in
    the flavour's units, prims, winding, primvars and transforms. The skin keeps its name and
    vertex order (char_case reads ``Skin``) and its local points are MakeHuman's in the new
    units, so the rig's offsets stay in the skin's local space: the transform above it (turned
    25° / -15°, scaled 1.2 for Maya; ``rotate`` (x, y, z) degrees about the head's centre for
    ``pose``) is the stage's business, as in a DCC's export."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    from facedt_usd.geometry import vertex_normals
    from facedt_usd.mesh import FaceMesh

    spec = DCC_FLAVOURS[flavour]
    z = np.load(MH / "shapes.npz", allow_pickle=True)
    k = float(z["meters_per_unit"]) / spec["mpu"]  # new units per MakeHuman unit
    src = Usd.Stage.Open(str(MH / "neutral.usda"))
    os.makedirs(folder, exist_ok=True)
    stage = Usd.Stage.Open(Sdf.Layer.CreateNew(os.path.join(folder, "neutral.usda")))
    UsdGeom.SetStageUpAxis(stage, spec["up"])
    UsdGeom.SetStageMetersPerUnit(stage, spec["mpu"])
    face = UsdGeom.Xform.Define(stage, "/Face")
    stage.SetDefaultPrim(face.GetPrim())
    if flavour == "maya":  # a group with pivots, as Maya writes it
        face.AddTranslateOp().Set(Gf.Vec3d(12.0, 160.0, -4.0))
        face.AddTranslateOp(opSuffix="pivot").Set(Gf.Vec3d(0.0, 70.0 * k / 10.0, 0.0))
        face.AddRotateXYZOp().Set(Gf.Vec3f(0.0, 25.0, 0.0))
        face.AddScaleOp().Set(Gf.Vec3f(1.2, 1.2, 1.2))
        face.AddTranslateOp(opSuffix="pivot", isInverseOp=True)
    elif flavour == "unreal":  # Y up, looking down +Z -> Z up, looking down +X
        face.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 90.0))
        face.AddRotateXYZOp().Set(Gf.Vec3f(90.0, 0.0, 90.0))
    elif flavour == "pose":  # turned about the head's centre
        centre = (z["points"].min(0) + z["points"].max(0)) / 2.0 * k
        face.AddTranslateOp(opSuffix="pivot").Set(Gf.Vec3d(*map(float, centre)))
        face.AddRotateXYZOp().Set(Gf.Vec3f(*map(float, rotate)))
        face.AddTranslateOp(opSuffix="pivot", isInverseOp=True)
    else:
        m = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 1, 0), -15.0))
        m.SetTranslateOnly(Gf.Vec3d(0.4, 0.0, -0.2))
        face.AddTransformOp().Set(m)
    for prim in src.GetPrimAtPath("/Face").GetChildren():
        mesh = UsdGeom.Mesh(prim)
        if not mesh:
            continue
        name = _maya_name(prim.GetName()) if flavour == "maya" else prim.GetName()
        pts = np.array(mesh.GetPointsAttr().Get(), np.float64) * k
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get(), np.int64)
        idx = idx0 = np.array(mesh.GetFaceVertexIndicesAttr().Get(), np.int64)
        out = UsdGeom.Mesh.Define(stage, f"/Face/{name}")
        if prim.GetCustomData():
            out.GetPrim().SetCustomData(prim.GetCustomData())
        out.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
        out.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        if flavour == "houdini":  # clockwise polygons, each reversed from its first corner
            idx = np.concatenate([np.r_[idx[s], idx[s + 1:s + c][::-1]]
                                  for s, c in zip(starts, counts)])
            out.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
        out.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
        pv = UsdGeom.PrimvarsAPI(out)
        nrm = vertex_normals(pts, FaceMesh(pts, counts, idx0).triangles).astype(np.float32)
        if flavour == "maya":
            out.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.catmullClark)
            pv.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray,
                             UsdGeom.Tokens.faceVarying).Set(Vt.Vec3fArray.FromNumpy(nrm[idx]))
            st = pv.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                  UsdGeom.Tokens.faceVarying)
            st.Set(Vt.Vec2fArray.FromNumpy((pts[:, :2] / max(np.ptp(pts), 1e-9))
                                           .astype(np.float32)))
            st.SetIndices(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
        elif flavour == "pose":
            out.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        elif flavour == "unreal":
            out.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            pv.CreatePrimvar("st0", Sdf.ValueTypeNames.TexCoord2fArray,
                             UsdGeom.Tokens.vertex).Set(Vt.Vec2fArray.FromNumpy(
                                 (pts[:, :2] / max(np.ptp(pts), 1e-9)).astype(np.float32)))
        else:
            out.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            pv.CreatePrimvar("N", Sdf.ValueTypeNames.Normal3fArray,
                             UsdGeom.Tokens.vertex).Set(Vt.Vec3fArray.FromNumpy(nrm))
            pv.CreatePrimvar("Cd", Sdf.ValueTypeNames.Color3fArray,
                             UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(0.8, 0.6, 0.5)]))
        if flavour == "maya" and name == "Skin":
            proxy = UsdGeom.Mesh.Define(stage, "/Face/Skin_proxy")  # a stand-in: not a target
            for a in ("points", "faceVertexCounts", "faceVertexIndices"):
                proxy.GetPrim().CreateAttribute(a, out.GetPrim().GetAttribute(a).GetTypeName()) \
                    .Set(out.GetPrim().GetAttribute(a).Get())
            proxy.CreatePurposeAttr(UsdGeom.Tokens.proxy)
    if flavour == "maya":  # an invisible rig helper: a small cube beside the head
        helper = UsdGeom.Mesh.Define(stage, "/Face/cluster_helper_GEO")
        c = np.array([[x, y, z_] for x in (0, 1) for y in (0, 1) for z_ in (0, 1)], float)
        helper.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(
            (c * 2.0 + [15.0, 70.0 * k / 10.0, 0.0]).astype(np.float32)))
        helper.CreateFaceVertexCountsAttr([4] * 6)
        helper.CreateFaceVertexIndicesAttr([0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6,
                                            0, 2, 6, 4, 1, 5, 7, 3])
        helper.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    stage.GetRootLayer().Save()
    extra = {}
    if "piece_names" in z:
        extra = dict(piece_names=np.array([_maya_name(n) if flavour == "maya" else n
                                           for n in map(str, z["piece_names"])]),
                     piece_start=z["piece_start"])
    np.savez(os.path.join(folder, "shapes.npz"), names=z["names"],
             offsets=z["offsets"].astype(np.float64) * k, points=z["points"].astype(np.float64) * k,
             skin_mask=z["skin_mask"], meters_per_unit=spec["mpu"], **extra)
    shutil.copy(MH / "contacts.json", os.path.join(folder, "contacts.json"))
    return folder


def lashes(folder, run):
    """How far the lash strips (:func:`lashes_variant`, or the lash lines of a one-mesh
    :func:`stylized_variant`) move in our eyeBlink_L / _R against the rig's upper lid pair
    vertices in ours (1 = with the lid, 0 = still); empty without them."""
    from pxr import Usd, UsdGeom, UsdSkel

    st = Usd.Stage.Open(sorted(glob.glob(os.path.join(run, "*.facedt.usda")))[0])
    con = json.load(open(os.path.join(folder, "contacts.json")))
    z = np.load(os.path.join(folder, "shapes.npz"), allow_pickle=True)
    out = []
    for side, prim, shape in (("eye_left", "EyeLeftLashes", "eyeBlink_L"),
                              ("eye_right", "EyeRightLashes", "eyeBlink_R")):
        moved = {}
        key = "lash_" + side.split("_")[1]
        if key in z.files:  # lash lines among the Skin mesh's pieces (one mesh)
            prim = "Skin"
        for piece in dict.fromkeys(("Skin", prim)):
            p = st.GetPrimAtPath(f"/Shot/Target/{piece}")
            if not p:
                return {}
            n = len(UsdGeom.Mesh(p).GetPointsAttr().Get())
            api = UsdSkel.BindingAPI(p)
            moved[piece] = np.zeros((n, 3))
            for name, t in zip(api.GetBlendShapesAttr().Get() or [],
                               api.GetBlendShapeTargetsRel().GetTargets()):
                if str(name) == shape:
                    moved[piece] = _dense_offsets(UsdSkel.BlendShape(st.GetPrimAtPath(t)), n)
        up = np.array(con[side]["pairs_upper_lower"])[:, 0]
        lid = float(np.linalg.norm(moved["Skin"][up], axis=1).mean())
        strip = moved[prim][z[key]] if key in z.files else moved[prim]
        out.append(float(np.linalg.norm(strip, axis=1).mean()) / max(lid, 1e-12))
    return {"lashes_follow": " / ".join(f"{v:.2f}" for v in out)}


def _skin_topology(ch):
    """(skin points (n, 3), triangles (t, 3)) of a character's Skin mesh."""
    from pxr import Usd, UsdGeom

    from facedt_usd.mesh import FaceMesh

    if ch["stage"] is None:
        m = FaceMesh(ch["points"], *ch["topology"])
        comp = m.components
        keep = comp == np.bincount(comp).argmax()
        tris = m.triangles[keep[m.triangles].all(1)]
        return ch["points"], tris
    st = Usd.Stage.Open(ch["stage"])
    skin = next(p for p in st.Traverse() if p.IsA(UsdGeom.Mesh) and p.GetName() == "Skin")
    m = UsdGeom.Mesh(skin)
    pts = ch["points"][ch["skin_mask"]]
    fm = FaceMesh(pts, np.array(m.GetFaceVertexCountsAttr().Get()),
                  np.array(m.GetFaceVertexIndicesAttr().Get()))
    return pts, fm.triangles


def mask_variant(ch, folder, vertices=1200, turn=20.0):
    """A coarse face mask of the character, as another studio's face rig may come: its skin
    cut in front of the ears (eye and mouth holes kept), quadric-decimated to about
    ``vertices`` vertices (fast-simplification, the ``dev`` extra), in metres, Z up and turned
    ``turn`` degrees about the up axis; its rig sampled at the new vertices (barycentric on
    the original skin), its lid and lip pairs found again from its own blink and
    jawOpen + mouthClose (as the ICT head's are)."""

    from examples.ictdata import closest_on_surface, decimate, sample

    pts, tris = _skin_topology(ch)
    sm = ch["skin_mask"]
    offs = ch["offsets"][:, sm]
    eyes, mouth, _ = _centres(ch)
    iod = float(np.linalg.norm(eyes[0] - eyes[1]))
    ec = (eyes[0] + eyes[1]) / 2
    q = pts - ec
    keep_v = (np.abs(q[:, 0]) < 1.05 * iod) & (q[:, 1] < 0.95 * iod) & \
        (pts[:, 1] > mouth[1] - 1.0 * iod) & (q[:, 2] > -0.55 * iod)
    # eye holes where the lids' margins are (a closed socket, MakeHuman's, is cut open): the
    # skin behind the lid pairs' depth inside the ellipse they span; a skin with its own eye
    # holes (ICT's) is left as it is, its rim is the lids' own
    pp = pts  # the pairs index the skin's points
    from facedt_usd.mesh import FaceMesh

    rim = np.unique(FaceMesh.from_triangles(pts, tris).boundary_edges)
    for e in ("eye_left", "eye_right"):
        pr = np.array(ch["contacts"][e]["pairs_upper_lower"])
        lid = pp[pr.ravel()]
        c = lid.mean(0)
        hw = 0.5 * float(np.ptp(lid[:, 0])) * 1.15
        hh = 0.5 * float(np.ptp(lid[:, 1])) * 0.9
        d = pts - c
        inside = (d[:, 0] / hw) ** 2 + (d[:, 1] / max(hh, 1e-9)) ** 2 < 1.0
        if inside[rim].any():
            continue
        keep_v &= ~(inside & (d[:, 2] < -0.1 * hh))
    cut = tris[keep_v[tris].all(1)]
    fm = FaceMesh.from_triangles(pts, cut)
    comp = fm.components
    big = comp == np.bincount(comp[np.unique(cut)]).argmax()
    cut = cut[big[cut].all(1)]
    used = np.unique(cut)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    p_cut, t_cut = pts[used], remap[cut]
    new, faces = decimate(p_cut, t_cut, vertices)
    tri, bary, _ = closest_on_surface(p_cut, t_cut, new)
    new = sample(p_cut, t_cut, tri, bary)
    o_new = sample(offs[:, used], t_cut, tri, bary)
    mm_unit = ch["mpu"] * 1000.0
    # metres, Z up (Y-up (x, y, z) -> (x, -z, y)), turned about the up axis
    a = np.radians(turn)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) @ \
        np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    scale = ch["mpu"]
    P = (new @ rot.T) * scale
    offs_m = (o_new @ rot.T) * scale
    _write_skin(folder, P, faces, 1.0)
    names = ch["names"]
    idx = {n.lower(): i for i, n in enumerate(names)}
    near, far = 1.0 / mm_unit, 3.0 / mm_unit  # 1 mm and 3 mm in the character's units
    skin = np.ones(len(new), bool)
    # a coarse lid has few vertices that its blink brings within 1 mm of the other lid's
    con = _lid_pairs(names, new, o_new, 2 * near, far, 2 * near)
    o = o_new[idx["jawopen"]] + o_new[idx["mouthclose"]]
    open_ = new + o_new[idx["jawopen"]]
    # coarse lips 2 mm apart at rest (MakeHuman's) have no vertex within 1 mm of the other lip
    cand = _pairs(new, new + o, np.linalg.norm(o_new[idx["jawopen"]], axis=1) > 3 * near,
                  -1.0, 4 * near, skin)
    con["lips"] = {"pairs_upper_lower": [
        (u, lo) for u, lo in cand if np.linalg.norm(open_[u] - open_[lo]) > 10 * near]}
    chm = dict(ch, points=P, offsets=offs_m, skin_mask=np.ones(len(P), bool), mpu=1.0,
               contacts=con)
    np.savez(os.path.join(folder, "shapes.npz"), names=np.array(names), offsets=offs_m,
             points=P, skin_mask=chm["skin_mask"], meters_per_unit=1.0)
    json.dump(_contacts(chm, P, offs_m), open(os.path.join(folder, "contacts.json"), "w"))
    return folder


def stylized_variant(base, style, folder, one_mesh=False, subsets=False):
    """The ``style`` ("anime") head of ``examples/stylized/make_stylized.py`` made from
    MakeHuman (``base`` "mh") or the ICT model's mean face (``"ict"``, the shared head's
    identity) *with its rig*, as a char_case folder: the style's warp applied to every shape of
    the base face's rig (MakeHuman's 52, the model's 57 expressions), so its blink still closes;
    the lips' truth is the warped sum jawOpen + mouthClose (the warp is not linear). The parts
    (eye whites, irises, highlights, lash lines, brows) hold still in the rig; only the Skin is
    scored. Pairs: MakeHuman's own; the ICT face's found from its own blink and warped sum (as
    :func:`load_ict`). ``one_mesh``: the parts are pieces of the Skin mesh, unnamed (a face
    exported as one mesh), or with ``subsets`` a face GeomSubset each named after them; the
    lash lines' vertex ids go to shapes.npz (``lash_left``, ``lash_right``) for
    :func:`lashes`."""
    sys.path.insert(0, str(REPO / "examples" / "stylized"))
    import make_stylized as ms

    from examples import ictdata

    if base == "mh":
        b = ms.mh_base()
        ch = load_mh()
        rest = ch["points"][ch["skin_mask"]]
        assert np.allclose(rest, b["points"], atol=1e-5), "MakeHuman's skin is not the npz's"
        names, offs = ch["names"], ch["offsets"][:, ch["skin_mask"]]
        con = {k: v for k, v in ch["contacts"].items() if k in ("eye_left", "eye_right", "lips")}
    else:
        b = ms.ict_base(None)  # the mean face: the source's own blink closes on it
        ict = ictdata.load_ict()
        names = [str(n) for n in ict["expression_names"]]
        offs = ict["expression_modes"][:, b["ict_ids"]].astype(np.float64)
        rest = b["points"]
        con = None
    skin_p, skin_t, parts = getattr(ms, style)(b)
    offs_w = np.array([ms.warp_points(b, style, rest + o) - skin_p for o in offs])
    idx = {n.lower(): i for i, n in enumerate(names)}
    # the warp is not linear: the warped jawOpen plus the warped mouthClose is not the warped
    # sum, and only the warped sum still seals; the lips' truth is that
    sealed = ms.warp_points(b, style, rest + offs[idx["jawopen"]] + offs[idx["mouthclose"]])
    if con is None:  # ICT: pairs from its own blink and jawOpen + mouthClose
        skin = np.ones(len(skin_p), bool)
        con = {}
        for eye, shape in (("eye_left", "eyeblink_l"), ("eye_right", "eyeblink_r")):
            o = offs_w[idx[shape]]
            con[eye] = {"pairs_upper_lower": _pairs(
                skin_p, skin_p + o, np.linalg.norm(o, axis=1) > 0.2, 0.3, 0.1, skin)}
        opened = skin_p + offs_w[idx["jawopen"]]
        cand = _pairs(skin_p, sealed, np.linalg.norm(offs_w[idx["jawopen"]], axis=1) > 0.3,
                      -1.0, 0.1, skin)
        con["lips"] = {"pairs_upper_lower": [
            (u, lo) for u, lo in cand if np.linalg.norm(opened[u] - opened[lo]) > 1.0]}
    os.makedirs(folder, exist_ok=True)
    written = ms.write_face(Path(folder) / "neutral.usda", skin_p, skin_t, parts, b["mpu"],
                            one_mesh, subsets)
    pts = np.concatenate([q for _, q in written])
    n_parts = len(pts) - len(skin_p)
    offs_all = np.concatenate([offs_w, np.zeros((len(offs_w), n_parts, 3))], axis=1)
    mask = np.r_[np.ones(len(skin_p), bool), np.full(n_parts, one_mesh)]
    starts = np.cumsum([0] + [len(q) for _, q in written])
    lash = {}
    for k, (name, _) in enumerate(written):
        side = {"LashesL": "left", "LashesR": "right"}.get(name)
        if one_mesh and side:
            lash[f"lash_{side}"] = np.arange(starts[k], starts[k + 1])
    chs = dict(names=names, skin_mask=mask, mpu=b["mpu"], contacts=con)
    np.savez(os.path.join(folder, "shapes.npz"), names=np.array(names), offsets=offs_all,
             points=pts, skin_mask=mask, meters_per_unit=b["mpu"], **lash)
    contacts = _contacts(chs, pts, offs_all)
    lp = np.array(contacts["lips"]["pairs_upper_lower"])
    contacts["lips"]["gap_closed_mm_mean"] = float(np.linalg.norm(
        sealed[lp[:, 0]] - sealed[lp[:, 1]], axis=1).mean() * b["mpu"] * 1000.0)
    json.dump(contacts, open(os.path.join(folder, "contacts.json"), "w"))
    return folder


def _write_skin(folder, points, tris, meters_per_unit):
    """``folder``/neutral.usda: one Mesh /Face/Skin (the default prim's), Z up."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    os.makedirs(folder, exist_ok=True)
    stage = Usd.Stage.Open(Sdf.Layer.CreateNew(os.path.join(folder, "neutral.usda")))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Face").GetPrim())
    m = UsdGeom.Mesh.Define(stage, "/Face/Skin")
    m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    m.GetFaceVertexCountsAttr().Set(Vt.IntArray([3] * len(tris)))
    m.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(
        np.asarray(tris).ravel().astype(np.int32)))
    stage.GetRootLayer().Save()


def _lid_pairs(names, rest, offs, moving, far, near, upper_axis=1):
    """{"eye_left" | "eye_right": {"pairs_upper_lower": ...}} from each eye's own blink
    (``offs`` (s, n, 3) in the order of ``names``): :func:`_pairs` of the vertices it moves
    more than ``moving``."""
    idx = {n.lower(): i for i, n in enumerate(names)}
    con = {}
    for eye, side in (("eye_left", "left"), ("eye_right", "right")):
        k = next(i for n, i in idx.items() if n.startswith("eyeblink") and (
            n.endswith(side) or n.endswith("_" + side[0])))
        o = offs[k]
        con[eye] = {"pairs_upper_lower": _pairs(
            rest, rest + o, np.linalg.norm(o, axis=1) > moving, far, near,
            np.ones(len(rest), bool), upper_axis)}
    return con


def _all_triangles(ch):
    """(t, 3) triangles of every piece of a character, in its point numbering."""
    from pxr import Usd, UsdGeom

    from facedt_usd.mesh import FaceMesh

    if ch["stage"] is None:
        return FaceMesh(ch["points"], *ch["topology"]).triangles
    tris, base = [], 0
    stage = Usd.Stage.Open(ch["stage"])
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            m = UsdGeom.Mesh(prim)
            n = len(m.GetPointsAttr().Get())
            fm = FaceMesh(ch["points"][base:base + n],
                          np.array(m.GetFaceVertexCountsAttr().Get()),
                          np.array(m.GetFaceVertexIndicesAttr().Get()))
            tris.append(fm.triangles + base)
            base += n
    return np.concatenate(tris)


def scan_variant(ch, folder, resolution=400, turn=25.0, noise_mm=0.03, jump=50.0, seed=0):
    """A raw front scan of the character (see the module docstring): the front render's
    pixels at ``resolution`` become the vertices (depth + ``noise_mm`` of noise), 2x2 pixel
    blocks the triangles unless their depth spans ``jump`` pixels, the largest piece kept; its
    rig sampled at the pixels (barycentric on the piece each sees), in millimetres, Z up,
    turned ``turn`` degrees; lid pairs from its own blink (vertices it brings within 1 mm
    from > 3 mm), lip pairs from jawOpen + mouthClose (within 2.5 mm, > 10 mm apart in
    jawOpen: fused lips show no inner lip line)."""
    from scipy.spatial import cKDTree

    from facedt_usd.mesh import FaceMesh
    from facedt_usd.raster import render

    P, T = ch["points"], _all_triangles(ch)
    r = render(P, T, resolution=resolution, shade=False, margin=0.02)
    ok = r.face_id >= 0
    rows, cols = np.nonzero(ok)
    grid = -np.ones(ok.shape, np.int64)
    grid[ok] = np.arange(ok.sum())
    pts = np.column_stack([r.unproject(np.c_[cols, rows].astype(float)), r.depth[ok]])
    corners, bary = T[r.face_id[ok]], r.bary[ok].astype(np.float64)
    offs = np.einsum("snkd,nk->snd", ch["offsets"][:, corners], bary)
    mm = ch["mpu"] * 1000.0
    pts[:, 2] += np.random.default_rng(seed).normal(0.0, noise_mm / mm, len(pts))
    a, b, c, d = grid[:-1, :-1], grid[:-1, 1:], grid[1:, :-1], grid[1:, 1:]
    tris = []
    for t in ((a, c, b), (b, c, d)):  # counter-clockwise seen from +Z (rows go down)
        t = np.stack([x.ravel() for x in t], 1)
        t = t[(t >= 0).all(1)]
        z = pts[t, 2]
        tris.append(t[np.ptp(z, axis=1) < jump / r.scale])
    tris = np.concatenate(tris)
    comp = FaceMesh.from_triangles(pts, tris).components
    used = np.unique(tris)
    tris = tris[(comp[tris] == np.bincount(comp[used]).argmax()).all(1)]
    used = np.unique(tris)
    remap = -np.ones(len(pts), np.int64)
    remap[used] = np.arange(len(used))
    pts, offs, tris = pts[used], offs[:, used], remap[tris]
    al = np.radians(turn)
    rot = np.array([[np.cos(al), -np.sin(al), 0], [np.sin(al), np.cos(al), 0], [0, 0, 1]]) @ \
        np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    Pm, Om = (pts @ rot.T) * mm, (offs @ rot.T) * mm
    _write_skin(folder, Pm, tris, 0.001)
    idx = {n.lower(): i for i, n in enumerate(ch["names"])}
    skin = np.ones(len(Pm), bool)
    con = _lid_pairs(ch["names"], Pm, Om, 2.0, 3.0, 1.0, upper_axis=2)
    jaw = Om[idx["jawopen"]]
    closed, open_ = Pm + jaw + Om[idx["mouthclose"]], Pm + jaw
    ids = np.flatnonzero(np.linalg.norm(jaw, axis=1) > 3.0)
    dd, jj = cKDTree(closed).query(closed[ids], k=64)
    lips = set()
    for i, ds, js in zip(ids, dd, jj):
        for dist, j in zip(ds, js):
            if dist < 2.5 and np.linalg.norm(open_[j] - open_[i]) > 10.0:
                lips.add((int(i), int(j)) if Pm[i, 2] > Pm[j, 2] else (int(j), int(i)))
                break
    con["lips"] = {"pairs_upper_lower": sorted(lips)}
    chm = dict(ch, points=Pm, offsets=Om, skin_mask=skin, mpu=0.001, contacts=con)
    np.savez(os.path.join(folder, "shapes.npz"), names=np.array(ch["names"]), offsets=Om,
             points=Pm, skin_mask=skin, meters_per_unit=0.001)
    json.dump(_contacts(chm, Pm, Om), open(os.path.join(folder, "contacts.json"), "w"))
    return folder


def _contacts(ch, rest, offs):
    """contacts.json of a character: its pairs with their rest and closed gaps (mm)."""
    sm = ch["skin_mask"]
    p, o = rest[sm], offs[:, sm]
    idx = {n.lower(): i for i, n in enumerate(ch["names"])}
    mm = ch["mpu"] * 1000.0
    out = {}
    for name, cfg in ch["contacts"].items():
        if not isinstance(cfg, dict) or "pairs_upper_lower" not in cfg:
            continue
        pr = np.array(cfg["pairs_upper_lower"])
        if name == "lips":
            closed = p + o[idx["jawopen"]] + o[idx["mouthclose"]]
        else:
            side = "left" if name == "eye_left" else "right"
            shape = next(i for n, i in idx.items() if n.startswith("eyeblink") and (
                n.endswith(side) or n.endswith("_" + side[0])))
            closed = p + o[shape]
        gap = lambda q: float(np.linalg.norm(q[pr[:, 0]] - q[pr[:, 1]], axis=1).mean() * mm)  # noqa: E731
        out[name] = {"pairs_upper_lower": pr.tolist(), "gap_rest_mm_mean": gap(p),
                     "gap_closed_mm_mean": gap(closed)}
    return out


# --------------------------------------------------------------------------- scoring


def _dense_offsets(bs, n):
    """(n, 3) offsets of a UsdSkel.BlendShape (sparse point indices filled in)."""
    full = np.zeros((n, 3))
    idx = bs.GetPointIndicesAttr().Get()
    o = np.array(bs.GetOffsetsAttr().Get(), np.float64)
    if idx is not None and len(idx):
        full[np.array(idx)] = o
    else:
        full[:] = o
    return full


def crossings(folder, run):
    """Deepest crossing (mm) at the rig's pairs in eyeBlink_L/_R and jawOpen + mouthClose, and
    the worst self-check of the report."""
    from pxr import Usd, UsdGeom, UsdSkel

    z = np.load(os.path.join(folder, "shapes.npz"), allow_pickle=True)
    con = json.load(open(os.path.join(folder, "contacts.json")))
    mm = float(z["meters_per_unit"]) * 1000.0
    st = Usd.Stage.Open(sorted(glob.glob(os.path.join(run, "*.facedt.usda")))[0])
    skin = st.GetPrimAtPath("/Shot/Target/Skin")
    p = np.array(UsdGeom.Mesh(skin).GetPointsAttr().Get(), np.float64)
    ours = {c.GetName(): _dense_offsets(UsdSkel.BlendShape(c), len(p))
            for c in skin.GetChildren() if c.IsA(UsdSkel.BlendShape)}

    def depth(off, pairs):
        pr = np.array(pairs)
        r = p[pr[:, 0]] - p[pr[:, 1]]
        now = (p + off)[pr[:, 0]] - (p + off)[pr[:, 1]]
        rn = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)
        return float(np.maximum(-(now * rn).sum(1), 0.0).max() * mm)

    eyes = max(depth(ours[n], con[e]["pairs_upper_lower"]) for e in ("eye_left", "eye_right")
               for n in ("eyeBlink_L", "eyeBlink_R") if n in ours)
    # the rig's own blink, measured alike: its lids overlap too (the upper one passes the lower)
    sm = z["skin_mask"]
    rig_blinks = [z["offsets"][i][sm].astype(np.float64) for i, n in enumerate(z["names"])
                  if str(n).lower().startswith("eyeblink")]
    rig_eyes = max((depth(o, con[e]["pairs_upper_lower"]) for e in ("eye_left", "eye_right")
                    for o in rig_blinks), default=float("nan"))
    lips = depth(ours["jawOpen"] + ours["mouthClose"], con["lips"]["pairs_upper_lower"])
    rep = json.load(open(os.path.join(run, "report.json")))
    tgt = next(iter(rep["targets"].values()))
    warn = sum(1 for s in tgt["shapes"].values() if (s.get("checks") or {}).get("status")
               == "warning")
    # wall times are in timings.json (report.json is deterministic), at the report's paths
    times = json.load(open(os.path.join(run, "timings.json")))
    t = next(iter(times["targets"].values()), {}).get("timings", {})
    seals = tgt.get("seals") or []
    seal = ", ".join(f"{x['opening']}+{x['closing']} {x['mode']} {x['status']}" for x in seals)
    return {"cross_blink_mm": round(eyes, 2), "rig_cross_blink_mm": round(rig_eyes, 2),
            "cross_lips_mm": round(lips, 2),
            "warned_shapes": warn, "contacts_s": round(t.get("contacts_s", 0.0), 2),
            "seal": seal or "none", "seal_s": round(t.get("seal_s", 0.0), 2),
            "transfer_s": round(t.get("total_s", 0.0), 1)}


def teeth(folder, run):
    """For a character with upper and lower teeth pieces (names holding "teeth" / "upper",
    "lower"): the upper teeth's largest mean motion over our shapes (the skull's teeth: the
    rig keeps them still), the largest Kabsch residual (RMS, mm) of either jaw in our shapes
    (0 = the teeth stay rigid), and the lower teeth's mean travel in jawOpen, ours and the
    rig's. Empty for characters without such pieces (ICT's teeth are one mesh with its head)."""
    from pxr import Usd, UsdGeom, UsdSkel

    from facedt_usd.transfer.pieces import kabsch

    z = np.load(os.path.join(folder, "shapes.npz"), allow_pickle=True)
    if "piece_names" not in z:
        return {}
    names = [str(n) for n in z["piece_names"]]
    start = list(z["piece_start"]) + [len(z["points"])]
    find = {w: next((i for i, n in enumerate(names) if "teeth" in n.lower() and w in n.lower()),
                    None) for w in ("upper", "lower")}
    if None in find.values():
        return {}
    tongue = next((i for i, n in enumerate(names) if "tongue" in n.lower()), None)
    if tongue is not None:
        find["tongue"] = tongue
    mm = float(z["meters_per_unit"]) * 1000.0
    st = Usd.Stage.Open(sorted(glob.glob(os.path.join(run, "*.facedt.usda")))[0])
    out, bend = {}, 0.0
    for w, k in find.items():
        prim = st.GetPrimAtPath(f"/Shot/Target/{names[k]}")
        rest = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), np.float64)
        ours = {t.name.lower(): _dense_offsets(UsdSkel.BlendShape(st.GetPrimAtPath(t)),
                                               len(rest))
                for t in UsdSkel.BindingAPI(prim).GetBlendShapeTargetsRel().GetTargets()}
        if w == "tongue":  # jawOpen: how far it turns (the rig's tongue turns with its jaw)
            a, b = start[k], start[k + 1]
            rig = [i for i, n in enumerate(z["names"]) if str(n).lower() == "jawopen"]

            def turn(o):
                r = kabsch(rest, rest + o)[0]
                return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))

            mine = turn(ours.get("jawopen", np.zeros_like(rest)))
            theirs = turn(z["offsets"][rig[0]][a:b].astype(np.float64)) if rig else float("nan")
            out["tongue_turn"] = f"{mine:.1f} ({theirs:.1f})"
            continue
        for o in ours.values():
            bend = max(bend, float(kabsch(rest, rest + o)[2]) * mm)
        if w == "upper":
            out["upper_teeth_mm"] = round(max((float(np.linalg.norm(o, axis=1).mean()) * mm
                                               for o in ours.values()), default=0.0), 2)
        else:
            rig = [i for i, n in enumerate(z["names"]) if str(n).lower() == "jawopen"]
            a, b = start[k], start[k + 1]
            travel = float(np.linalg.norm(ours.get("jawopen", np.zeros((1, 3))),
                                          axis=1).mean()) * mm
            rig_travel = float(np.linalg.norm(z["offsets"][rig[0]][a:b], axis=1).mean()) * mm \
                if rig else float("nan")
            out["jaw_travel"] = f"{travel:.1f} ({rig_travel:.1f})"
    out["teeth_bend_mm"] = round(bend, 2)
    return out


def score(folder, out, facedt=FACEDT):
    r = subprocess.run([sys.executable, str(TOOL), facedt, folder, out], capture_output=True,
                       text=True)
    last = (r.stdout.strip().splitlines() or [""])[-1]
    figs = dict(kv.split("=", 1) for kv in last.split(": ", 1)[-1].split() if "=" in kv)
    if r.returncode != 0 and not figs:
        return {"error": (r.stderr or r.stdout).strip()[-200:]}
    figs.update(crossings(folder, os.path.join(out, "run")))
    figs.update(teeth(folder, os.path.join(out, "run")))
    figs.update(lashes(folder, os.path.join(out, "run")))
    return figs


COLUMNS = [("eye_left_closure", "blink L"), ("eye_right_closure", "blink R"),
           ("lid_gap_excess_mm", "lid excess mm"), ("lips_excess_mm", "lips excess mm"),
           ("cosine_median", "cos med"), ("cross_blink_mm", "cross blink"),
           ("rig_cross_blink_mm", "rig's cross blink"), ("cross_lips_mm", "cross jO+mC"),
           ("warned_shapes", "warned"), ("upper_teeth_mm", "upper teeth mm"),
           ("teeth_bend_mm", "teeth bend mm"), ("jaw_travel", "jawOpen teeth mm (rig)"),
           ("tongue_turn", "jawOpen tongue deg (rig)"), ("lashes_follow", "lashes / lid L / R"),
           ("seal", "seal pair (report)"), ("contacts_s", "contacts s"), ("seal_s", "seal s"),
           ("transfer_s", "transfer s")]


def table(rows):
    print("| case | " + " | ".join(c[1] for c in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for name, r in rows:
        if "error" in r:
            print(f"| {name} | error: {r['error']} |")
            continue
        print(f"| {name} | " + " | ".join(str(r.get(k, "")) for k, _ in COLUMNS) + " |")


def timing():
    """Transfer stage seconds on MakeHuman without and with the contact rows (in-process)."""
    from facedt_usd import api

    tmp = tempfile.mkdtemp()
    shot = os.path.join(tmp, "shot.usda")
    r = subprocess.run([sys.executable, str(TOOL), FACEDT, str(MH), tmp], capture_output=True,
                       text=True)
    if not os.path.exists(shot):
        print("timing: could not make the shot", r.stderr[-200:])
        return
    src = "/Shot/Source/ICTHead/ICTHead"
    print("| contact rows | transfer stage s | contacts s | factorize s | solve s |")
    print("|---|---|---|---|---|")
    for rep in range(2):
        for w in (0.0, None):
            opts = {} if w is None else {"transfer.contact_weight": w}
            out = tempfile.mkdtemp()
            t0 = time.perf_counter()
            report = api.process(shot, out, source=src, targets=["/Shot/Target"], options=opts)
            del t0
            t = next(iter(report.targets.values()))["timings"]
            print(f"| {'off' if w == 0 else 'on'} | {report.timings['transfer']:.2f} | "
                  f"{t.get('contacts_s', 0):.2f} | {t['factorize_s']:.2f} | {t['solve_s']:.2f} |")


def build_case(case, out, chars):
    """The char_case folder of one case name (``makehuman``, ``mh-eyes1.5``, ``ict-mask`` ...)
    under ``out``/``case``/char (MakeHuman's own folder for ``makehuman``); ``chars`` caches the
    loaded characters between calls."""
    base, _, warp = case.partition("-")
    if base == "makehuman" and not warp:
        folder = str(MH)
    else:
        if base not in chars and warp not in ("anime", "anime1", "anime1s"):
            chars[base] = load_mh() if base == "mh" else load_ict()
        if not warp:  # the character as it is (the ICT head with its own rig and pairs)
            ch = chars[base]
            folder = write_variant(ch, ch["points"], ch["offsets"], os.path.join(out, case, "char"))
        elif warp == "mask":
            folder = mask_variant(chars[base], os.path.join(out, case, "char"))
        elif warp == "parted-mask":  # the coarse mask of the parted character
            folder = mask_variant(parted_character(chars[base]),
                                  os.path.join(out, case, "char"))
        elif warp.startswith("scan"):  # scan (25°), scan45: turned 45°
            folder = scan_variant(chars[base], os.path.join(out, case, "char"),
                                  turn=float(warp[4:] or 25))
        elif warp.startswith("cut"):  # cut0, cut10, cut25: cracked scans, turned
            folder = scan_variant(chars[base], os.path.join(out, case, "char"),
                                  turn=float(warp[3:] or 0), jump=2.5)
        elif warp in ("anime", "anime1", "anime1s"):
            folder = stylized_variant(base, "anime", os.path.join(out, case, "char"),
                                      one_mesh=warp != "anime", subsets=warp == "anime1s")
        elif warp in DCC_FLAVOURS and base == "mh":
            folder = dcc_variant(os.path.join(out, case, "char"), warp)
        elif warp.startswith(("pitch", "roll", "yaw")) and base == "mh":  # pitch15, roll-10
            axis = next(a for a in ("pitch", "roll", "yaw") if warp.startswith(a))
            deg = float(warp[len(axis):])
            rot = {"pitch": (deg, 0.0, 0.0), "yaw": (0.0, deg, 0.0), "roll": (0.0, 0.0, deg)}
            folder = dcc_variant(os.path.join(out, case, "char"), "pose", rot[axis])
        elif warp in ("bust", "body", "body2", *BODY_TURNS) and base == "mh":
            folder = body_variant(os.path.join(out, case, "char"), arms=warp != "bust",
                                  rotate=BODY_TURNS.get(warp), separate=warp == "body2")
        elif warp in ("skinned", "skinned-bind") and base == "mh":
            folder = skinned_variant(os.path.join(out, case, "char"), warp == "skinned-bind")
        elif warp == "lashes" and base == "mh":
            folder = lashes_variant(os.path.join(out, case, "char"))
        elif (warp.startswith("beard") or warp == "moustache") and base == "mh":
            folder = beard_variant(os.path.join(out, case, "char"),
                                   "moustache" if warp == "moustache" else "full",
                                   int(warp[5:] or 1) if warp.startswith("beard") else 1)
        elif warp in ("glasses", "rims") and base == "mh":
            folder = glasses_variant(os.path.join(out, case, "char"), warp == "glasses")
        elif warp.startswith("parted"):  # parted: jawOpen 0.15 at rest, partedN: N %
            folder = parted_variant(chars[base], os.path.join(out, case, "char"),
                                    float(warp[6:] or 15) / 100.0)
        elif warp.startswith(("sleepy", "wide")):  # both blinks (eyeWides) 0.3 / N %
            kind, share = ("eyeblink", warp[6:]) if warp.startswith("sleepy") else \
                ("eyewide", warp[4:])
            eyes = tuple(n.lower() for n in chars[base]["names"]
                         if n.lower().startswith(kind))
            folder = parted_variant(chars[base], os.path.join(out, case, "char"),
                                    float(share or 30) / 100.0, eyes)
        elif warp.startswith("dense") and base == "mh":
            folder = dense_variant(os.path.join(out, case, "char"), int(warp[5:] or 1))
        else:
            kind, k = WARPS[warp]
            folder = variant(chars[base], kind, k, os.path.join(out, case, "char"))
    return folder


def main():
    ap = argparse.ArgumentParser()
    cases = ["makehuman"] + [f"mh-{k}" for k in WARPS] + [f"ict-{k}" for k in WARPS] + \
        ["mh-parted", "mh-sleepy", "mh-mask", "ict-mask", "mh-scan", "ict-scan", "mh-dense3",
         "mh-glasses", "mh-rims", "mh-lashes", "mh-anime", "mh-anime1", "mh-anime1s",
         "ict-anime", "mh-maya", "mh-houdini", "mh-unreal", "mh-pitch15", "mh-roll10",
         "mh-bust", "mh-body", "mh-bodyx", "mh-bodyz", "mh-body2", "mh-skinned",
         "mh-skinned-bind", "mh-beard", "mh-moustache"]
    ap.add_argument("--cases", default=",".join(cases))
    ap.add_argument("--out", default=None)
    ap.add_argument("--timing", action="store_true")
    ap.add_argument("--facedt", default=FACEDT, help="the facedt-usd command to score")
    ap.add_argument("--options", nargs="*", default=[],
                    help="key=value settings passed to every run (facedt-usd --set)")
    a = ap.parse_args()
    if a.timing:
        timing()
        return 0
    out = a.out or tempfile.mkdtemp(prefix="facedt-chars-")
    facedt = a.facedt
    if a.options:  # char_case.py runs one command: a wrapper that adds the settings
        os.makedirs(out, exist_ok=True)
        facedt = os.path.join(out, "facedt-usd-with-options")
        sets = " ".join(f"--set {shlex.quote(kv)}" for kv in a.options)
        with open(facedt, "w") as fh:
            fh.write(f'#!/bin/sh\nexec {shlex.quote(str(a.facedt))} "$@" {sets}\n')
        os.chmod(facedt, 0o755)
    rows = []
    chars = {}
    for case in a.cases.split(","):
        t0 = time.perf_counter()
        folder = build_case(case, out, chars)
        r = score(folder, os.path.join(out, case, "out"), facedt)
        rows.append((case, r))
        print(f"{case}: {r} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
