import json

import pytest

from facedt_usd.config import Config
from facedt_usd.errors import EXIT_CODES, FaceDTError, LandmarkError, UsageError
from facedt_usd.report import Report


def test_flat_and_nested_overrides():
    c = Config.from_dict({"render.resolution": "768", "landmarks": {"subset": "all"},
                          "output.review": "false", "correspondence.closest_weights": "1,10"})
    assert c.render.resolution == 768
    assert c.landmarks.subset == "all"
    assert c.output.review is False
    assert c.correspondence.closest_weights == (1.0, 10.0)
    # base is kept
    c2 = Config.from_dict({"strict": True}, base=c)
    assert c2.render.resolution == 768 and c2.strict


@pytest.mark.parametrize("values, msg", [
    ({"render.nope": 1}, "unknown option"),
    ({"bogus": 1}, "unknown option"),
    ({"render.resolution": "big"}, "expects a int"),
    ({"render.resolution": 10}, "64..8192"),
    ({"landmarks.subset": "some"}, "inner"),
])
def test_bad_options(values, msg):
    with pytest.raises(UsageError, match=msg):
        Config.from_dict(values)


def test_exit_codes_are_distinct_and_documented():
    codes = list(EXIT_CODES.values())
    assert len(set(codes)) == len(codes)
    assert 0 not in codes and 1 not in codes
    import facedt_usd.errors as e
    for name, code in EXIT_CODES.items():
        assert f"{code:<4}  {name}" in e.__doc__


def test_error_dict_and_prefix():
    err = LandmarkError("no face found (confidence 0.12)", prim="/Chars/Girl/Face")
    assert str(err) == "/Chars/Girl/Face: no face found (confidence 0.12)"
    d = err.to_dict()
    assert d["exit_code"] == 6 and d["stage"] == "landmarks" and d["prim"] == "/Chars/Girl/Face"
    assert isinstance(err, FaceDTError)


def test_report_json_round_trip(tmp_path):
    import numpy as np
    r = Report()
    r.add("warning", "/A", "left uncorrected")
    r.faces["/A"] = {"vertex_ids": np.arange(3), "points": np.int64(3),
                     "confidence": float("nan")}
    with r.timed("read"):
        pass
    path = r.write(str(tmp_path / "r" / "report.json"))
    data = json.loads(open(path).read())
    assert data["faces"]["/A"]["vertex_ids"] == [0, 1, 2] and data["faces"]["/A"]["points"] == 3
    assert data["faces"]["/A"]["confidence"] is None
    assert data["findings"][0]["severity"] == "warning"
    assert "timings" not in data and data["status"] == "ok" and data["schema_version"] == 1
    assert "read" in r.timings_dict()["stages"]
    assert len(r.warnings()) == 1
    with pytest.raises(ValueError):
        r.add("fatal", "/A", "x")


def test_report_sections_declared_once():
    """to_dict writes exactly the sections declared in report.SECTIONS, in that order, and each
    field of Report is one of them."""
    import dataclasses

    from facedt_usd.report import SECTIONS
    names = [n for n, _ in SECTIONS]
    assert list(Report().to_dict()) == names
    fields = {f.name for f in dataclasses.fields(Report)} - {"timings"}  # -> timings.json
    assert fields <= set(names), fields - set(names)


def test_timings_leave_the_report_for_timings_json():
    """Every *_s figure and every timings block of the targets section moves to timings.json at
    the same path; nothing else does."""
    r = Report()
    r.targets["/T"] = {"landmark_pairs": 40, "timings": {"total_s": 1.5},
                       "correspondence": {"markers": 46, "solve_s": 0.2},
                       "shapes": {"smile": {"moving_points": 9, "solve_s": 0.01}}}
    r.timings["read"] = 0.123456
    doc, times = r.to_dict(), r.timings_dict()
    assert doc["targets"]["/T"] == {"landmark_pairs": 40, "correspondence": {"markers": 46},
                                    "shapes": {"smile": {"moving_points": 9}}}
    assert times["targets"]["/T"] == {"timings": {"total_s": 1.5},
                                      "correspondence": {"solve_s": 0.2},
                                      "shapes": {"smile": {"solve_s": 0.01}}}
    assert times["stages"] == {"read": 0.1235}
