"""The shipped demo shot, end to end with the built-in detector (what the README's first
command runs): every shape lands on the other-topology, metre, Z-up target, moves the right
region, and the outputs check out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from facedt_usd import api

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom  # noqa: E402

from tests.test_pipeline import read_offsets  # noqa: E402

SHOT = Path(__file__).resolve().parents[1] / "examples" / "demo" / "shot.usda"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    report = api.process(str(SHOT), str(out))
    return report, out


def test_demo_runs_with_detected_landmarks(demo):
    report, out = demo
    assert report.exit_code == 0
    for prim, face in report.faces.items():
        assert face["confidence"] > 0.5, prim
        assert face["view"] == "+Z"
        assert len(face["used"]) >= 40
        det = face["detector"]  # provenance of the detected landmarks
        assert det["name"] == "sdm" and len(det["model_sha256"]) == 12
        assert det["regions"] == ["eye", "mouth", "brow"] and det["regions_skipped"] == []
        assert "ms" not in det
    assert report.outputs["validation_errors"] == {"wrapper": 0, "delta": 0}
    assert report.outputs["verify"]["/Shot/Target/Head"]["shapes_checked"] == 26
    for name in ("Face", "Head"):
        assert (out / "review" / f"{name}.exr").stat().st_size > 0
        assert (out / "review" / f"{name}.png").stat().st_size > 0
    data = json.loads((out / "report.json").read_text())
    assert len(data["targets"]["/Shot/Target/Head"]["shapes"]) == 26


def test_demo_shapes_move_the_right_regions(demo):
    report, _ = demo
    shapes = read_offsets(report.path("wrapper"), "/Shot/Target/Head")
    stage = Usd.Stage.Open(report.path("wrapper"))
    pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/Shot/Target/Head")).GetPointsAttr()
                     .Get(), dtype=np.float64)
    # target is Z-up, metres, looking along -Y: +X is the character's left, +Z up
    centre = (pts.min(0) + pts.max(0)) / 2
    height = pts[:, 2].max() - pts[:, 2].min()

    def peak(name):
        off = shapes[name][0]
        return pts[np.argmax(np.linalg.norm(off, axis=1))] - centre, np.linalg.norm(off, axis=1)

    p, mag = peak("eyeBlink_L")
    assert p[0] > 0 and p[2] > 0  # the character's left eye, upper half of the head
    assert 0.003 < mag.max() < 0.03  # a lid closing: millimetres, in metres
    p, _ = peak("eyeBlink_R")
    assert p[0] < 0
    p, mag = peak("jawOpen")
    assert p[2] < 0 and mag.max() > 0.005  # the chin goes down
    # the crown barely moves (the source's browInnerUp moves its own crown 0.23 mm; no source
    # shape moves it more)
    top = pts[:, 2] > pts[:, 2].max() - 0.05 * height
    for name, (off, _) in shapes.items():
        assert np.linalg.norm(off[top], axis=1).max() < 5e-4, name


def test_a_target_turned_to_look_along_x_gets_the_landmarks_it_gets_facing_front(demo,
                                                                                 tmp_path):
    """The demo's target turned 90 degrees about the stage's up axis (it looks along +X): the
    +Z view finds nothing, the search finds it in an axis view and keeps that view as the +Z
    one would be kept, so its landmarks are the same vertices as facing the front."""
    from pxr import Sdf

    report, _ = demo
    text = Sdf.Layer.FindOrOpen(str(SHOT)).ExportToString()
    text = text.replace("@./", f"@{SHOT.parent.as_posix()}/")
    shot = tmp_path / "shot.usda"
    shot.write_text(text)
    stage = Usd.Stage.Open(str(shot))
    UsdGeom.Xformable(stage.GetPrimAtPath("/Shot/Target")).AddRotateZOp().Set(90.0)
    stage.GetRootLayer().Save()
    turned = api.process(str(shot), str(tmp_path / "out"), options={"output.review": False})
    assert turned.exit_code == 0
    face = turned.faces["/Shot/Target/Head"]
    assert face["view"] in ("+X", "-X"), face["views_tried"]
    np.testing.assert_array_equal(face["vertex_ids"],
                                  report.faces["/Shot/Target/Head"]["vertex_ids"])


def test_a_target_looking_down_is_turned_to_the_source_s_pose(demo, tmp_path):
    """The demo's target pitched 15 degrees (a head looking down: the eye line that squares up
    a turned face does not see it): the transfer turns it to the source's pose, so its lids
    are seen from the front as the source's are and its blinks close as the upright target's
    do, with no shape warned (seen from above, its blinks closed 0.81 / 0.82 and two shapes
    warned)."""
    from pxr import Sdf

    report, _ = demo
    text = Sdf.Layer.FindOrOpen(str(SHOT)).ExportToString()
    shot = tmp_path / "shot.usda"
    shot.write_text(text.replace("@./", f"@{SHOT.parent.as_posix()}/"))
    stage = Usd.Stage.Open(str(shot))
    UsdGeom.Xformable(stage.GetPrimAtPath("/Shot/Target")).AddRotateXOp().Set(15.0)
    stage.GetRootLayer().Save()
    got = api.process(str(shot), str(tmp_path / "out"), options={"output.review": False})
    assert got.exit_code == 0
    said = [f.message for f in got.findings if "against the source" in f.message]
    assert len(said) == 1 and "pitch +15" in said[0], said
    shapes = got.targets["/Shot/Target/Head"]["shapes"]
    upright = report.targets["/Shot/Target/Head"]["shapes"]
    for name, eye in (("eyeBlink_L", "eye_left"), ("eyeBlink_R", "eye_right")):
        assert abs(shapes[name]["checks"][eye]["closure"]
                   - upright[name]["checks"][eye]["closure"]) < 0.01, name
    assert all(s["checks"]["status"] == "ok" for s in shapes.values()), \
        [n for n, s in shapes.items() if s["checks"]["status"] != "ok"]


def test_a_mirrored_target_closes_its_lids_and_is_drawn_front_side_out(tmp_path):
    """The demo's target under a mirroring scale (a mirrored character): its landmarks swap
    sides with it, and its lid margins are found (they were not while its skin was culled as
    seen from inside), so the blinks are held and checked like the plain target's."""
    from pxr import Sdf

    text = Sdf.Layer.FindOrOpen(str(SHOT)).ExportToString()
    shot = tmp_path / "shot.usda"
    shot.write_text(text.replace("@./", f"@{SHOT.parent.as_posix()}/"))
    stage = Usd.Stage.Open(str(shot))
    UsdGeom.Xformable(stage.GetPrimAtPath("/Shot/Target")).AddScaleOp(
        opSuffix="mirror").Set((-1.0, 1.0, 1.0))
    stage.GetRootLayer().Save()
    report = api.process(str(shot), str(tmp_path / "out"), options={"output.review": False})
    assert report.exit_code == 0
    assert not [f for f in report.findings if "margins were not found" in f.message]
    checks = report.targets["/Shot/Target/Head"]["shapes"]
    for shape, eye in (("eyeBlink_L", "eye_left"), ("eyeBlink_R", "eye_right")):
        got = checks[shape]["checks"][eye]
        assert got is not None and abs(got["closure"] - got["source_closure"]) < 0.15, got


def _lens(centre, normal, across, radius, half, n=32):
    """A closed thin disc (a spectacle lens) at ``centre`` facing ``normal``."""
    up = np.cross(normal, across)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = radius * (np.cos(a)[:, None] * across + np.sin(a)[:, None] * up)
    pts = np.vstack([centre + ring + half * normal, centre + ring - half * normal,
                     [centre + half * normal, centre - half * normal]])
    faces = [[2 * n, j, (j + 1) % n] for j in range(n)]
    faces += [[2 * n + 1, n + (j + 1) % n, n + j] for j in range(n)]
    faces += [[j, n + j, n + (j + 1) % n, (j + 1) % n] for j in range(n)]
    return pts, faces


def test_glasses_on_the_target_are_looked_through_and_stay_still(demo, tmp_path):
    """The demo's target wearing glasses: two closed lenses 0.4 eye distances in
    front of its eyes, a prim of their own under the target. They touch nothing of the face,
    so they are worn: the landmarks are lifted through them onto the lids (not onto the
    lenses), the lid margins are found behind them, and the lenses stay still in every
    shape."""
    from pxr import Sdf, Vt

    report, _ = demo
    ids = np.asarray(report.faces["/Shot/Target/Head"]["vertex_ids"])
    text = Sdf.Layer.FindOrOpen(str(SHOT)).ExportToString()
    shot = tmp_path / "shot.usda"
    shot.write_text(text.replace("@./", f"@{SHOT.parent.as_posix()}/"))
    stage = Usd.Stage.Open(str(shot))
    head = stage.GetPrimAtPath("/Shot/Target/Head")
    cache = UsdGeom.XformCache()
    to_world = np.asarray(cache.GetLocalToWorldTransform(head))
    pts = np.asarray(UsdGeom.Mesh(head).GetPointsAttr().Get(), np.float64)
    world = pts @ to_world[:3, :3] + to_world[3, :3]
    right, left = world[ids[36:42]].mean(0), world[ids[42:48]].mean(0)
    mouth = world[ids[48:60]].mean(0)
    eye = float(np.linalg.norm(left - right))
    across = (left - right) / eye
    normal = np.cross(across, (right + left) / 2 - mouth)
    normal /= np.linalg.norm(normal)
    if np.dot(normal, (right + left) / 2 - world.mean(0)) < 0:
        normal = -normal
    points, faces = [], []
    for c in (right, left):
        p, f = _lens(c + 0.4 * eye * normal, normal, across, 0.3 * eye, 0.01 * eye)
        faces += [[len(points and np.vstack(points)) + k for k in face] for face in f]
        points.append(p)
    points = np.vstack(points)
    target = np.asarray(cache.GetLocalToWorldTransform(stage.GetPrimAtPath("/Shot/Target")))
    local = (points - target[3, :3]) @ np.linalg.inv(target[:3, :3])
    glasses = UsdGeom.Mesh.Define(stage, "/Shot/Target/Glasses")
    glasses.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(local.astype(np.float32)))
    glasses.CreateFaceVertexCountsAttr([len(f) for f in faces])
    glasses.CreateFaceVertexIndicesAttr([int(k) for f in faces for k in f])
    stage.GetRootLayer().Save()
    out = api.process(str(shot), str(tmp_path / "out"), source="/Shot/Source/Face",
                      targets=["/Shot/Target"], options={"output.review": False})
    assert out.exit_code == 0
    face = out.faces["/Shot/Target"]
    assert face["worn_points"] == len(points)
    # the target's prims are read sorted by path: the Glasses' points come before the Head's
    got = np.asarray(face["vertex_ids"])[36:48] - len(points)
    assert (got >= 0).all()  # on the head, not on a lens
    moved = np.linalg.norm(world[got] - world[ids[36:48]], axis=1)
    assert moved.mean() < 0.05 * eye, moved  # where the bare head has them
    assert all(face["correction"][e].startswith("corrected") for e in ("eye_left", "eye_right"))
    tgt = out.targets["/Shot/Target"]
    assert tgt["pieces"][0]["margins"]["eye_left"] == "loop"
    lens_rules = {p["rule"] for p in tgt["pieces"] if p.get("prim") == "/Shot/Target/Glasses"}
    assert lens_rules == {"still"}
    from pxr import UsdSkel

    wrapper = Usd.Stage.Open(out.path("wrapper"))
    authored = wrapper.GetPrimAtPath("/Shot/Target/Glasses")
    if UsdSkel.BindingAPI(authored).GetBlendShapesAttr().Get():  # shapes that move nothing
        for dense, _ in read_offsets(out.path("wrapper"), "/Shot/Target/Glasses").values():
            assert not dense.any()


def test_a_target_modelled_with_its_lips_apart_seals_in_jawopen_plus_mouthclose(demo,
                                                                                 tmp_path):
    """The demo's target with a third of its own transferred jawOpen put into its neutral (a
    relaxed jaw, as scans and many rigs are): jawOpen + mouthClose brings its lips to the
    source's closed gap (``seal_mode = closed``, the default), where held as at rest they stay
    open (``rest``); the seal's self-check reports which. (The demo's source lips cross a
    little at rest: their closed gap is the floor, ``seal_closed_floor``.)"""
    report, _ = demo
    jaw = read_offsets(report.path("wrapper"), "/Shot/Target/Head")["jawOpen"][0]
    stage = Usd.Stage.Open(str(SHOT))
    head = UsdGeom.Mesh(stage.GetPrimAtPath("/Shot/Target/Head"))
    rest = np.asarray(head.GetPointsAttr().Get(), dtype=np.float64)
    layer = tmp_path / "parted.usda"
    parted = Usd.Stage.CreateNew(str(layer))
    parted.GetRootLayer().subLayerPaths.append(str(SHOT))
    UsdGeom.SetStageMetersPerUnit(parted, UsdGeom.GetStageMetersPerUnit(stage))
    UsdGeom.SetStageUpAxis(parted, UsdGeom.GetStageUpAxis(stage))
    UsdGeom.Mesh(parted.OverridePrim("/Shot/Target/Head")).CreatePointsAttr().Set(
        (rest + 0.3 * jaw).astype(np.float32))
    parted.GetRootLayer().Save()
    seals = {}
    for mode in ("closed", "rest"):
        got = api.process(str(layer), str(tmp_path / mode),
                          options={"output.review": False, "transfer.seal_mode": mode})
        assert got.exit_code == 0
        seals[mode] = got.targets["/Shot/Target/Head"]["seals"][0]
    closed, held = seals["closed"], seals["rest"]
    assert (closed["opening"], closed["closing"]) == ("jawOpen", "mouthClose")
    assert closed["rest_gap_mm"] > 3 * closed["closed_gap_mm"] > 0, closed
    assert closed["gap_mm"] - closed["closed_gap_mm"] < 0.3, closed
    assert closed["crossing_mm"] < 0.3 and closed["status"] == "ok", closed
    assert held["gap_mm"] > closed["rest_gap_mm"] - 0.3 and held["status"] == "ok", held
