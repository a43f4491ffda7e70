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
    assert np.array_equal(parts["aovs"]["Z"], r.depth)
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
    assert img.shape == (128, 128, 3)
    # thumbnail carries the colour code (BGR on disk)
    blue = np.array(COLOURS["moved"][::-1])
    red = np.array(COLOURS["corrected"][::-1])
    assert (np.abs(img.astype(int) - red).max(axis=2) < 3).any()
    assert result.moved.any() and (np.abs(img.astype(int) - blue).max(axis=2) < 3).any() or \
        not (result.moved & ~result.corrected & result.used).any()
    write_contact_sheet(tmp_path / "sheet.png", [("a", tmp_path / "f.png"),
                                                 ("missing", tmp_path / "nope.png")], cell=64)
    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    assert sheet.shape == (84, 128, 3)
