"""The rule machinery: rules return problems, a RuleSet runs them all in order, the first error
is raised with its class's exit code and every problem attached."""

from __future__ import annotations

import numpy as np
import pytest

from facedt_usd.checks import Rule, RuleSet, raise_for
from facedt_usd.checks.job import JOB_RULES
from facedt_usd.checks.mesh import MESH_RULES
from facedt_usd.errors import JobError, MeshError
from facedt_usd.job import FaceInput
from facedt_usd.mesh import inconsistent_edges, seam_pairs, weld_map


class _Two(Rule):
    name = "two"
    description = "yields an error and a warning"
    error = MeshError

    def check(self, subject):
        yield self.fail("/A", "first")
        yield self.warn("/A", "second")


class _Raises(Rule):
    name = "raises"
    description = "a helper it calls raises a FaceDTError"

    def check(self, subject):
        raise JobError("from a helper", prim="/B")


def test_every_rule_runs_in_order_and_the_first_error_is_raised():
    rules = RuleSet([_Raises(), _Two()])
    problems = rules.run(None)
    assert [(p.rule, p.severity) for p in problems] == [
        ("raises", "error"), ("two", "error"), ("two", "warning")]
    assert problems[0].exit_code == 4 and problems[1].exit_code == 5 and not problems[2].exit_code
    with pytest.raises(JobError, match=r"/B: from a helper \(and 1 more problem") as e:
        raise_for(problems)
    assert e.value.problems == problems
    raise_for([p for p in problems if p.severity == "warning"])  # warnings only: no raise


def test_every_shipped_rule_has_a_unique_name_and_a_one_line_description():
    from facedt_usd.usd.check import OUTPUT_RULES
    from facedt_usd.usd.rules import STAGE_RULES

    named = [n for rs in (STAGE_RULES, MESH_RULES, JOB_RULES, OUTPUT_RULES)
             for n, _ in rs.describe()]
    assert len(named) == len(set(named))
    for rs in (STAGE_RULES, MESH_RULES, JOB_RULES, OUTPUT_RULES):
        for name, text in rs.describe():
            assert text and "\n" not in text, name


def _quad_strip(n=4):
    """Two rows of n+1 points, n quads, counter-clockwise seen from +Z."""
    pts = [(x, y, 0.0) for y in (0, 1) for x in range(n + 1)]
    quads = [[i, i + 1, n + 2 + i, n + 1 + i] for i in range(n)]
    return np.asarray(pts, float), np.full(n, 4), np.asarray(quads).ravel()


def test_mesh_rules_name_the_points_and_polygons():
    pts, c, i = _quad_strip()
    pts[3, 1] = np.nan
    face = FaceInput("/M", pts, c, i)
    [p] = [p for p in MESH_RULES.run(face) if p.severity != "info"]
    assert p.rule == "mesh-finite-points" and "(point 3)" in p.message
    pts, c, i = _quad_strip()
    flipped = i.reshape(-1, 4).copy()
    flipped[1::2] = flipped[1::2, ::-1]
    problems = MESH_RULES.run(FaceInput("/M", pts, c, flipped.ravel()))
    assert [p.rule for p in problems if p.severity == "error"] == ["mesh-winding"]


def test_seams_are_chains_of_coincident_boundary_vertices_and_weld_to_the_lowest_index():
    pts, c, i = _quad_strip(2)
    # a second strip sharing the first one's top row, not welded to it
    top = pts[3:] + 0.0
    pts2 = np.concatenate([pts, top, top + [0, 1, 0]])
    tris = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4],
                     [6, 7, 10], [6, 10, 9], [7, 8, 11], [7, 11, 10]])
    pairs = seam_pairs(pts2, tris, 1e-9)
    assert pairs.tolist() == [[3, 6], [4, 7], [5, 8]]
    assert not len(inconsistent_edges(tris))
    rep = weld_map(len(pts2), pairs)
    assert rep[6] == 3 and rep[8] == 5 and rep[9] == 9
    # a pair some shape moves apart (lips meant to open) is not a seam
    off = np.zeros((1, len(pts2), 3))
    off[0, 6:9] = [0, 0, 1]
    assert not len(seam_pairs(pts2, tris, 1e-9, off))
