"""Another source than ICT: MakeHuman's own 52-shape ARKit rig onto characters with their rig.

``tests/bench/characters.py`` scores every target from the shipped ICT head (the source
``../shared/tools/char_case.py`` is built on). This bench swaps the source: MakeHuman's
``face.usda`` (SkelRoot ``/Face``: ``Skin`` with 52 sparse UsdSkel BlendShapes, eyes, teeth and
tongue as meshes of their own, decimetres) onto the ICT head and its variants, each scored
against its own rig the way char_case scores (the same definitions, the rig's pairs from its own
blink and jawOpen + mouthClose, :func:`characters.build_case`):

* ``blink L / R``: how far our blink closes the rig's lid pairs, 1 = as far as the rig's blink
  (``(rest - ours) / (rest - rig)``, the mean pair distance; of our two blinks the one that
  closes that eye more);
* ``lid excess``: our closed lid gap minus the rig's (mm, worst eye); ``lips excess``: the lip
  pairs' gap after jawOpen + mouthClose minus the rig's (the closed gaps of contacts.json, as
  char_case reads them);
* ``cos med``: median cosine of each transferred shape against the rig's of the same name
  (names matched without case, Left/_L and Right/_R alike), over the vertices the rig moves;
* ``exit`` and the report's seal pair, and the shapes whose self-check warns.

usage: python tests/bench/reverse.py [--cases ict,ict-mask,ict-eyes1.5,mh-anime] [--out DIR]
       [--facedt COMMAND] [--source head|bust|body]

Two rigs of different artists disagree on more than their proportions (where the lids meet,
how far the lips press): read the figures as the ICT-source tables are read, against the same
character scored from ICT (``characters.py --cases ict``).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import characters  # noqa: E402  (the bench next to this one: the characters and their rigs)

SOURCE = characters.MH / "face.usda"


def canon(name: str) -> str:
    n = re.sub(r"_?(Left|L)$", "#L", name)
    return re.sub(r"_?(Right|R)$", "#R", n).lower()


def run_case(folder, out, facedt, source=SOURCE):
    """Run facedt-usd with ``source`` onto ``folder``/neutral.usda; the figures (dict)."""
    from pxr import Usd, UsdGeom, UsdSkel

    os.makedirs(out, exist_ok=True)
    shot = os.path.join(out, "shot.usda")
    with open(shot, "w") as fh:
        fh.write(f"""#usda 1.0
(
    defaultPrim = "Shot"
    metersPerUnit = 0.1
    upAxis = "Y"
)
def Xform "Shot"
{{
    def Xform "Source" ( prepend references = @{Path(source).resolve()}@ ) {{ }}
    def Xform "Target" ( prepend references = @{Path(folder).resolve() / 'neutral.usda'}@ ) {{ }}
}}
""")
    t0 = time.perf_counter()
    r = subprocess.run([facedt, "process", shot, "-o", os.path.join(out, "run"), "--source",
                        "/Shot/Source", "--target", "/Shot/Target"], capture_output=True,
                       text=True)
    res = {"exit": r.returncode, "seconds": round(time.perf_counter() - t0, 1)}
    if r.returncode != 0:
        res["error"] = (r.stderr or r.stdout).strip().splitlines()[-1][:160]
        return res
    z = np.load(os.path.join(folder, "shapes.npz"), allow_pickle=True)
    con = json.load(open(os.path.join(folder, "contacts.json")))
    mm = float(z["meters_per_unit"]) * 1000.0
    sm = z["skin_mask"]
    rest = z["points"][sm].astype(np.float64)
    rig = {canon(str(n)): z["offsets"][i][sm].astype(np.float64)
           for i, n in enumerate(z["names"])}
    st = Usd.Stage.Open(sorted(glob.glob(os.path.join(out, "run", "*.facedt.usda")))[0])
    skin = st.GetPrimAtPath("/Shot/Target/Skin")
    ours = {}
    for t in UsdSkel.BindingAPI(skin).GetBlendShapeTargetsRel().GetTargets():
        ours[canon(t.name)] = characters._dense_offsets(
            UsdSkel.BlendShape(st.GetPrimAtPath(t)), len(rest))
    assert len(np.array(UsdGeom.Mesh(skin).GetPointsAttr().Get())) == len(rest)

    def gap(q, pairs):
        p = np.asarray(pairs)
        return float(np.linalg.norm(q[p[:, 0]] - q[p[:, 1]], axis=1).mean()) * mm

    worst = -np.inf
    for eye, shape in (("eye_left", "eyeblink#l"), ("eye_right", "eyeblink#r")):
        pairs = con[eye]["pairs_upper_lower"]
        g_rest = gap(rest, pairs)
        g_rig = con[eye].get("gap_closed_mm_mean", gap(rest + rig[shape], pairs))
        g = min(gap(rest + ours[n], pairs) for n in ("eyeblink#l", "eyeblink#r") if n in ours)
        res[f"blink_{eye[4]}"] = round((g_rest - g) / max(g_rest - g_rig, 1e-9), 3)
        worst = max(worst, g - g_rig)
    res["lid_excess_mm"] = round(worst, 2)
    lp = con["lips"]["pairs_upper_lower"]
    if lp and "jawopen" in ours and "mouthclose" in ours:
        # the rig's own sealed gap (a warped character's truth is its warped sum, not the sum
        # of its warped shapes)
        g_rig = con["lips"].get("gap_closed_mm_mean",
                                gap(rest + rig["jawopen"] + rig["mouthclose"], lp))
        res["lips_excess_mm"] = round(gap(rest + ours["jawopen"] + ours["mouthclose"], lp)
                                      - g_rig, 2)
    cos = []
    for n, o in ours.items():
        if n not in rig:
            continue
        tr = rig[n]
        mv = np.linalg.norm(tr, axis=1) > 1e-6 * np.ptp(rest, 0).max()
        if mv.sum() >= 10:
            cos.append(float((o[mv] * tr[mv]).sum()
                             / (np.linalg.norm(o[mv]) * np.linalg.norm(tr[mv]) + 1e-30)))
    res["shapes_compared"] = len(cos)
    res["cos_med"] = round(float(np.median(cos)), 3) if cos else None
    rep = json.load(open(os.path.join(out, "run", "report.json")))
    tgt = rep["targets"]["/Shot/Target"]
    res["warned"] = sum(1 for s in tgt.get("shapes", {}).values()
                        if s.get("checks", {}).get("status") == "warning")
    res["seal"] = "; ".join(f"{s.get('opening')}+{s.get('closing')} {s.get('status', '')}"
                            for s in tgt.get("seals", [])) or "none"
    return res


COLUMNS = ("exit", "blink_l", "blink_r", "lid_excess_mm", "lips_excess_mm", "cos_med",
           "shapes_compared", "warned", "seal", "seconds")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="ict,ict-mask,ict-eyes1.5,ict-short,mh-anime")
    ap.add_argument("--out", default=None)
    ap.add_argument("--facedt", default=characters.FACEDT)
    ap.add_argument("--source", default="head", choices=("head", "bust", "body"),
                    help="MakeHuman's rig as it is, or its head on a body "
                         "(characters.body_variant: shoulders and a torso / legs and T arms)")
    a = ap.parse_args()
    out = a.out or tempfile.mkdtemp(prefix="facedt-reverse-")
    source = SOURCE
    if a.source != "head":
        source = Path(characters.body_variant(os.path.join(out, f"source-{a.source}"),
                                              arms=a.source == "body", src=SOURCE)) / \
            "neutral.usda"
    chars, rows = {}, []
    for case in a.cases.split(","):
        folder = characters.build_case(case, out, chars)
        r = run_case(folder, os.path.join(out, case, "out"), a.facedt, source)
        rows.append((case, r))
        print(f"{case}: {r}", file=sys.stderr)
    print("| case (from MakeHuman) | " + " | ".join(COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for case, r in rows:
        print(f"| {case} | " + " | ".join(str(r.get(c, "")) for c in COLUMNS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
