import os
from pathlib import Path

import numpy as np
import pytest

import facedt_usd.usd  # noqa: F401  (registers the schema)
from facedt_usd.job import Inbetween, ShapeResult, TargetResult

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "usd"


def shared_data() -> Path:
    env = os.environ.get("FACEDT_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


@pytest.fixture
def fixtures() -> Path:
    return FIXTURES


def fake_results(job, seed=0, scale=0.1):
    """Random transferred shapes on every target, same names and inbetweens as the source."""
    rng = np.random.default_rng(seed)
    out = []
    for t in job.targets:
        n = len(t.points)
        shapes = []
        for s in job.source.blend_shapes:
            off = rng.normal(0, scale, (n, 3))
            off[rng.random(n) < 0.5] = 0.0  # half the points still: exercises sparse storage
            ibs = tuple(Inbetween(ib.name, ib.weight, rng.normal(0, scale, (n, 3)))
                        for ib in s.inbetweens)
            nrm = rng.normal(0, scale, (n, 3)) if s.normal_offsets is not None else None
            shapes.append(ShapeResult(s.name, off, ibs, nrm))
        lm = np.full(68, -1)
        lm[:10] = np.arange(10) % n
        out.append(TargetResult(
            prim_path=t.prim_path, shapes=tuple(shapes), landmarks=lm,
            source_landmarks=np.where(lm >= 0, np.arange(68) % len(job.source.points), -1),
            source_prim=job.source.prim_path,
            closest_source_vertex=np.arange(n) % len(job.source.points),
            correspondence_distance=rng.random(n).astype(np.float32)))
    return out
