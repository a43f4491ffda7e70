"""Blender (bpy from PyPI) imports our output wrapper: shape keys with the same names whose
positions match the solver's points. Skipped when bpy (or pxr beside it) is absent.

    /work/venv-blender/bin/python -m pytest tests/optional/test_blender.py -q
"""

import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytest.importorskip("pxr")

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from facedt_usd.usd.author import write_outputs  # noqa: E402
from facedt_usd.usd.read import read_job  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from usd.conftest import FIXTURES, fake_results  # noqa: E402

pytestmark = pytest.mark.blender


def test_blender_imports_shape_keys(tmp_path):
    job = read_job(FIXTURES / "skel_basic.usda")
    # Blender shape keys have no inbetweens: check the primary shapes
    res = fake_results(job)
    out = write_outputs(job, res, str(tmp_path), {"version": "test"})
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=out["wrapper"]) == {"FINISHED"}
    target = res[0]
    n = len(job.targets[0].points)
    objs = [o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys
            and len(o.data.vertices) == n
            and "Tgt" in o.name + (o.parent.name if o.parent else "")]
    assert objs, [o.name for o in bpy.data.objects]
    keys = objs[0].data.shape_keys.key_blocks
    names = [k.name for k in keys]
    for s in target.shapes:
        assert s.name in names
    basis = np.array([v.co[:] for v in keys[0].data])
    worst = 0.0
    for s in target.shapes:
        co = np.array([v.co[:] for v in keys[s.name].data])
        # Blender may convert units/axes on import: compare the deltas up to the basis' frame
        worst = max(worst, float(np.abs((co - basis) - s.offsets).max()))
    print(f"\nblender shape key max error {worst:.3g}")
    assert worst < 1e-5
