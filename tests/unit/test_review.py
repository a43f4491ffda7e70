"""Review EXR and thumbnails, read back with OpenImageIO."""

import numpy as np
import OpenImageIO as oiio
import pytest

from facedt_usd.config import LandmarkConfig, RenderConfig
from facedt_usd.review import (
    COLOURS,
    read_face_review,
    write_contact_sheet,
    write_face_review,
)

from .test_locate import BoxDetector, face_mesh


@pytest.fixture(scope="module")
def result():
    from facedt_usd.landmarks.locate import locate_landmarks

    mesh = face_mesh()
    return locate_landmarks(mesh, mesh.points, BoxDetector(), LandmarkConfig(),
                            RenderConfig(resolution=128))


def test_exr_parts_channels_attributes(tmp_path, result):
    exr, png = tmp_path / "face.exr", tmp_path / "face.png"
    write_face_review(exr, png, result, "Synth", {"shot": "s010", "prim": "/Synth/Face"})
    inp = oiio.ImageInput.open(str(exr))
    names = []
    k = 0
    while inp.seek_subimage(k, 0):
        names.append(inp.spec().getattribute("name"))
        assert inp.spec().getattribute("DateTime") is None
        k += 1
    inp.close()
    assert names == ["beauty", "landmarks", "ids", "aovs"]
    back = read_face_review(exr)
    parts, attrs = back["parts"], back["attributes"]
    assert set(parts["aovs"]) == {"bary.R", "bary.G", "bary.B", "Z", "N.X", "N.Y", "N.Z"}
    assert set(parts["beauty"]) == {"R", "G", "B", "A"}
    fid = parts["ids"]["faceId"]
    r = result.raster
    assert fid.dtype == np.uint32
    expect = np.where(r.face_id >= 0, r.face_id, 0xFFFFFFFF).astype(np.uint32)
    assert (fid == expect).all() and (fid == 0xFFFFFFFF).any()
    # Z: distance from the camera plane at facedt:cameraZ, positive, +inf where empty
    z = parts["aovs"]["Z"]
    cam = attrs["facedt:cameraZ"]
    assert np.isinf(z[~r.valid]).all() and (z[~r.valid] > 0).all()
    assert (z[r.valid] > 0).all() and cam > r.depth[r.valid].max()
    np.testing.assert_allclose(z[r.valid], cam - r.depth[r.valid], rtol=1e-6)
    # nearer surface = smaller distance (the canonical depth grows towards the camera)
    near = np.unravel_index(np.argmax(np.where(r.valid, r.depth, -np.inf)), z.shape)
    assert z[near] == z[r.valid].min()
    assert np.array_equal(parts["aovs"]["bary.G"], r.bary[:, :, 1])
    assert np.array_equal(parts["aovs"]["N.Z"], r.normal[:, :, 2])
    # premultiplied: colour is zero where alpha is
    a = parts["beauty"]["A"]
    assert (parts["beauty"]["R"][a == 0] == 0).all() and (a[r.valid] == 1).all()
    det = np.asarray(attrs["facedt:detected"]).reshape(68, 2)
    assert np.allclose(det, result.detected, atol=1e-3)
    ref = np.asarray(attrs["facedt:refined"]).reshape(68, 2)
    assert np.array_equal(ref, result.refined.astype(np.float32))
    ids = [int(v) for v in attrs["facedt:vertexIds"].split(",")]
    assert ids == result.vertex_ids.tolist()
    assert attrs["facedt:used"] == "".join("1" if u else "0" for u in result.used)
    assert attrs["facedt:confidence"] == pytest.approx(result.confidence, abs=1e-6)
    assert attrs["facedt:view"] == "+Z" and attrs["facedt:meta:shot"] == "s010"
    # the landmarks part shows the colour code: some red (corrected) and grey (unused) pixels
    lm = np.stack([parts["landmarks"][c] for c in "RGB"], 2)
    red = np.asarray(COLOURS["corrected"]) / 255.0
    assert (np.abs(lm - red).max(axis=2) < 0.01).any()
    # no temp files left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.exr", "face.png"]


def test_camera_depth_of_an_empty_raster():
    from facedt_usd.raster import render
    from facedt_usd.review.exr import camera_depth

    r = render(np.zeros((3, 3)), np.zeros((0, 3), int), resolution=8)
    z, cam = camera_depth(r)
    assert np.isinf(z).all() and cam == 1.0


def test_deterministic_bytes(tmp_path, result):
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    write_face_review(a, tmp_path / "a.png", result, "T", {"k": "v"})
    write_face_review(b, tmp_path / "b.png", result, "T", {"k": "v"})
    assert a.read_bytes() == b.read_bytes()
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    write_face_review(a, None, result, "T", {"k": "other"})
    assert a.read_bytes() != b.read_bytes()


def test_thumbnail_and_contact_sheet(tmp_path, result):
    import cv2

    write_face_review(tmp_path / "f.exr", tmp_path / "f.png", result, "Face", {})
    img = cv2.imread(str(tmp_path / "f.png"))
    assert img.shape == (2 * 128 + 26, 2 * 128, 3)  # twice the render, plus the legend
    # thumbnail carries the colour code (BGR on disk)
    blue = np.array(COLOURS["moved"][::-1])
    red = np.array(COLOURS["corrected"][::-1])
    assert (np.abs(img.astype(int) - red).max(axis=2) < 3).any()
    assert result.moved.any() and (np.abs(img.astype(int) - blue).max(axis=2) < 3).any() or \
        not (result.moved & ~result.corrected & result.used).any()
    write_contact_sheet(tmp_path / "sheet.png", [("a", tmp_path / "f.png"),
                                                 ("missing", tmp_path / "nope.png")], cell=64)
    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    assert sheet.shape == (64 + 24 + 26, 128, 3)  # one title bar, the tiles, one legend


def test_classes_and_legend(result):
    from facedt_usd.review import LEGEND, landmark_classes
    from facedt_usd.review.thumbnail import legend_strip

    cls = landmark_classes(result)
    assert set(cls) <= set(COLOURS) and {c for c, _ in LEGEND} == set(COLOURS)
    assert cls.count("unused") == int((~result.used).sum())
    assert cls.count("corrected") == int((result.corrected & result.used).sum())
    # corrected does not read as an alarm: it is not the red of "disagrees"
    assert COLOURS["corrected"] != COLOURS["disagrees"]
    assert max(COLOURS["corrected"][1:]) > COLOURS["corrected"][0]
    strip = legend_strip(900)
    for c in ("detected", "corrected", "authored", "unused"):
        assert (np.abs(strip.astype(int) - COLOURS[c]).max(axis=2) < 3).any(), c


def test_seeded_points_are_read_from_kind_and_drawn_in_their_colour(result):
    import dataclasses

    from facedt_usd.review import landmark_classes
    from facedt_usd.review.thumbnail import draw_landmarks

    assert "seeded" not in landmark_classes(result)
    kind = result.kind.copy()
    picks = np.r_[np.flatnonzero(result.used)[:2], np.flatnonzero(~result.used)[:1]]
    kind[picks] = "seeded"
    seeded = dataclasses.replace(result, kind=kind)
    cls = landmark_classes(seeded)
    assert [cls[i] for i in picks] == ["seeded"] * 3 and cls.count("seeded") == 3
    img = draw_landmarks(seeded.raster.image, seeded, scale=2)
    magenta = np.asarray(COLOURS["seeded"])
    assert (np.abs(img.astype(int) - magenta).max(axis=2) < 3).any()
    assert not (np.abs(draw_landmarks(result.raster.image, result, scale=2).astype(int)
                       - magenta).max(axis=2) < 3).any()


def test_labels_change_the_image_and_authored_disagreement_is_marked(result):
    import dataclasses

    from facedt_usd.review.thumbnail import draw_landmarks

    plain = draw_landmarks(result.raster.image, result, scale=2)
    lab = draw_landmarks(result.raster.image, result, scale=2, labels=True)
    assert plain.shape == lab.shape and (plain != lab).any()
    authored = dataclasses.replace(result, view="override", source="override")
    from facedt_usd.review import landmark_classes

    assert set(landmark_classes(authored)) <= {"authored", "unused"}
    dis = np.zeros(68, bool)
    k = int(np.flatnonzero(result.used)[0])
    dis[k] = True
    marked = draw_landmarks(result.raster.image, authored, scale=2, disagree=dis,
                            detections=result.detected + 5)
    red = np.asarray(COLOURS["disagrees"])
    assert (np.abs(marked.astype(int) - red).max(axis=2) < 3).any()
    assert landmark_classes(authored, dis)[k] == "disagrees"


def test_authored_disagreement_against_the_detector(result):
    import dataclasses

    from facedt_usd.review import authored_disagreement

    from .test_locate import BoxDetector

    vp = np.asarray(result.vertex_pixels, float).copy()
    k = 30  # nose tip, used: put the "authored" point far from the detection
    vp[k] += 25
    authored = dataclasses.replace(result, view="override", source="override",
                                   vertex_pixels=vp)
    det = BoxDetector()
    found = authored_disagreement(authored, det, 0.5, 0.1)
    assert found is not None
    dis, pts, conf = found
    assert dis[k] and conf > 0.5 and pts.shape == (68, 2)
    # a detector that trusts nothing on this render: no verdict
    assert authored_disagreement(authored, BoxDetector(scale=0.1), 0.5, 0.1) is None


def test_failure_image(tmp_path, result):
    import cv2

    from facedt_usd.review import write_failure_image

    img = write_failure_image(tmp_path / "f_failed.png", result.raster, result.detected, 0.31,
                              "+Z yaw+10", [{"view": "+Z", "confidence": 0.2},
                                            {"view": "+Z yaw+10", "confidence": 0.31}],
                              0.5, title="/Face")
    back = cv2.imread(str(tmp_path / "f_failed.png"))[:, :, ::-1]
    assert np.array_equal(back, img) and img.shape[0] == 2 * 128 + 26
    assert (np.abs(img.astype(int) - (255, 160, 40)).max(axis=2) < 3).any()  # candidates


def test_the_pieces_line_names_a_one_mesh_faces_parts_by_their_subsets():
    from facedt_usd.review.run import _pieces_text

    pieces = [{"piece": "skin", "prim": "/Shot/Target", "rule": "transfer"},
              {"piece": "component@10", "prim": "/Shot/Target/Body", "subset": "LashesL",
               "rule": "follow_skin", "matched_by": "hair"},
              {"piece": "component@20", "prim": "/Shot/Target/Body", "subset": "LashesR",
               "rule": "follow_skin", "matched_by": "hair"},
              {"piece": "component@30", "prim": "/Shot/Target/Teeth", "rule": "rigid",
               "matched_by": "group", "source_group": list(range(16))}]
    assert _pieces_text(pieces) == ("skin: transfer, LashesL: follow_skin (hair), LashesR: "
                                    "follow_skin (hair), Teeth: rigid (group of 16)")
