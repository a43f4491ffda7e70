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
    r.faces["/A"] = {"ids": np.arange(3), "c": np.float32(0.5), "nan": float("nan")}
    with r.timed("read"):
        pass
    path = r.write(str(tmp_path / "r" / "report.json"))
    data = json.loads(open(path).read())
    assert data["faces"]["/A"]["ids"] == [0, 1, 2]
    assert data["faces"]["/A"]["nan"] is None
    assert data["findings"][0]["severity"] == "warning"
    assert "read" in data["timings"]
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
    fields = {f.name for f in dataclasses.fields(Report)}
    assert fields <= set(names), fields - set(names)
