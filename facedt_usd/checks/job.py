"""Rules on the job as a whole and on where it will be written (pure Python/numpy).

They run after the stage and mesh rules, on a :class:`RunInputs`: the job read from the stage,
the landmark ids and seeds given from outside (``--landmarks-json``, ``--seed``, API overrides)
and the output files the command will write.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from facedt_usd.checks import Rule, RuleSet
from facedt_usd.errors import AuthoringError, FaceDTError, JobError, MeshError
from facedt_usd.frame import canonical_frame
from facedt_usd.job import Job
from facedt_usd.landmarks.ids import LandmarkIds
from facedt_usd.landmarks.seeds import Seeds, seeds_from_array

__all__ = ["RunInputs", "JOB_RULES", "LandmarkOverridesRule", "LandmarkSeedsRule", "FrameRule",
           "OutputFolderRule", "face_seeds"]


@dataclass
class RunInputs:
    """What the job rules look at.

    job : the Job read from the stage
    overrides : {prim path: 68 raw values} landmark ids given instead of detection
    overrides_origin : where they came from (``landmarks JSON <file>``, ``overrides``)
    outdir : the output folder, or None (``validate``: nothing is written)
    outputs : {role: (path, "file" or "folder")} the names the command will write in outdir
    front : the ``--front`` direction, or None for the job's / stage's default
    seeds : {prim path: raw seeds data} given from outside (``--seed``, landmarks JSON
        ``{"seeds": {...}}`` entries, API ``seeds=``)
    seeds_origin : {prim path: where its seeds came from}
    """

    job: Job
    overrides: dict = field(default_factory=dict)
    overrides_origin: str = "overrides"
    outdir: str | None = None
    outputs: dict = field(default_factory=dict)
    front: object = None
    seeds: dict = field(default_factory=dict)
    seeds_origin: dict = field(default_factory=dict)


def face_seeds(face, seeds: dict, origins: dict | None = None) -> Seeds | None:
    """The :class:`Seeds` of ``face`` (a FaceInput): those given from outside (``seeds``
    {prim: raw data}), else its ``primvars:facedt:seeds``, else None. Raises LandmarkIdsError."""
    prim = face.prim_path
    if prim in seeds:
        origin = (origins or {}).get(prim, "seeds")
        return Seeds.parse(seeds[prim], face.points, prim, origin)
    if face.seeds is None:
        return None
    origin = "primvars:facedt:seeds"
    return Seeds.parse(seeds_from_array(face.seeds, prim, origin), face.points, prim, origin)


class LandmarkOverridesRule(Rule):
    name = "landmark-overrides"
    description = "landmark ids given from outside name a face of the job and fit its mesh"
    error = JobError

    def check(self, r: RunInputs):
        faces = {f.prim_path: f for f in (r.job.source, *r.job.targets)}
        for prim, values in r.overrides.items():
            face = faces.get(prim)
            if face is None:
                yield self.fail(prim, f"{r.overrides_origin} names a prim that is not a face of "
                                "this job; valid prims: " + ", ".join(faces)
                                + " (fix the key, or add the prim with --target)")
                continue
            try:
                LandmarkIds.parse(values, len(face.points), prim, r.overrides_origin)
            except JobError as exc:  # LandmarkIdsError
                yield self.fail(prim, exc.detail, type(exc))


class LandmarkSeedsRule(Rule):
    name = "landmark-seeds"
    description = ("seed points given from outside name a face of the job and fit its mesh; "
                   "seeds of a face that has landmark ids are not used (the ids win)")
    error = JobError

    def check(self, r: RunInputs):
        faces = {f.prim_path: f for f in (r.job.source, *r.job.targets)}
        for prim in r.seeds:
            if prim not in faces:
                origin = r.seeds_origin.get(prim, "seeds")
                yield self.fail(prim, f"{origin} names a prim that is not a face of this job; "
                                "valid prims: " + ", ".join(faces)
                                + " (fix the prim path, or add the prim with --target)")
        for prim, face in faces.items():
            try:
                seeds = face_seeds(face, r.seeds, r.seeds_origin)
            except JobError as exc:  # LandmarkIdsError
                yield self.fail(prim, exc.detail, type(exc))
                continue
            if seeds is None:
                continue
            ids = (r.overrides_origin if prim in r.overrides else
                   "primvars:facedt:landmarks" if face.landmarks is not None else None)
            if ids:
                yield self.warn(prim, f"the seeds ({seeds.origin}) are not used: landmark ids "
                                f"are given ({ids}) and win; drop one of the two")


class FrameRule(Rule):
    name = "canonical-frame"
    description = ("every face can be put in the canonical frame: the front direction is not "
                   "the up axis and the face has an extent seen from the front")
    error = MeshError

    def check(self, r: RunInputs):
        front = r.front if r.front is not None else r.job.front
        for face in (r.job.source, *r.job.targets):
            try:
                used = np.zeros(len(face.points), bool)
                used[np.asarray(face.face_vertex_indices, np.int64)] = True
                canonical_frame(face.points, face.local_to_world, r.job.up_axis, front,
                                mask=used, name=face.prim_path)
            except FaceDTError as exc:
                hint = ("" if "front" not in exc.detail else
                        "; pass --front (+Z, -Y...) or author facedt:front on the job prim")
                yield self.fail(exc.prim or face.prim_path, exc.detail + hint, type(exc))


class OutputFolderRule(Rule):
    name = "output-folder"
    description = ("the output folder can be created and written, and no output name is taken "
                   "by something of the wrong kind (a file where a folder goes, or the reverse)")
    error = AuthoringError

    def check(self, r: RunInputs):
        if r.outdir is None:
            return
        out = os.path.abspath(r.outdir)
        existing = out
        while not os.path.exists(existing):
            parent = os.path.dirname(existing)
            if parent == existing:
                break
            existing = parent
        if not os.path.isdir(existing):
            yield self.fail(existing, f"is a file, so the output folder {out} cannot be created "
                            "there: choose another -o OUTDIR")
            return
        if not os.access(existing, os.W_OK | os.X_OK):
            what = "output folder" if existing == out else f"folder that would hold {out}"
            yield self.fail(existing, f"the {what} is not writable by this user: fix its "
                            "permissions or choose another -o OUTDIR")
            return
        for role, (path, kind) in r.outputs.items():
            if kind == "folder" and os.path.exists(path) and not os.path.isdir(path):
                yield self.fail(path, f"the {role} folder's name is taken by a file: remove or "
                                "rename it, or choose another -o OUTDIR")
            elif kind == "file" and os.path.isdir(path):
                yield self.fail(path, f"the {role} file's name is taken by a folder: remove or "
                                "rename it, or choose another -o OUTDIR")


JOB_RULES = RuleSet([LandmarkOverridesRule(), LandmarkSeedsRule(), FrameRule(),
                     OutputFolderRule()])
"""The job rules in run order."""
