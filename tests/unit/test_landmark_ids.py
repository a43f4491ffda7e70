import numpy as np
import pytest

from facedt_usd.errors import JobError, LandmarkIdsError
from facedt_usd.landmarks.ids import LandmarkIds


def test_valid_ids_read_only_and_integral_floats_accepted():
    lm = LandmarkIds.parse([float(i) for i in range(68)], 100, "/m", "primvar")
    assert lm.ids.dtype == np.int64 and lm.ids[5] == 5 and lm.used.all()
    with pytest.raises(ValueError):
        lm.ids[0] = 3


@pytest.mark.parametrize("values, words", [
    ([0.7] + [1] * 67, "0.7"),
    (["a"] * 68, "integers"),
    (list(range(67)), "68 ids"),
    ([200] * 68, "vertex 200"),
    ([-2] + [1] * 67, "vertex -2"),
    ([-1] * 68, "every landmark"),
    ("0 1 2", "list"),
    ([[1, 2], [3]], "flat list"),
    ([np.nan] + [1] * 67, "non-finite"),
    ([True] * 68, "bool"),
])
def test_bad_ids_one_error_class_naming_prim_and_origin(values, words):
    with pytest.raises(LandmarkIdsError) as ei:
        LandmarkIds.parse(values, 100, "/Face/Skin", "landmarks JSON")
    msg = str(ei.value)
    assert msg.startswith("/Face/Skin: landmarks JSON:") and words in msg and "-1" in msg
    assert isinstance(ei.value, JobError) and ei.value.exit_code == 4
