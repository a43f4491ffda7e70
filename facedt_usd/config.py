"""Options of every stage: frozen dataclasses with documented defaults.

:class:`Config` bundles them; :func:`Config.from_dict` takes the flat ``{"stage.option": value}``
or nested ``{"stage": {"option": value}}`` forms used by the job prim and the CLI, and rejects
unknown keys with a :class:`UsageError` naming them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from facedt_usd.errors import UsageError

__all__ = [
    "RenderConfig", "LandmarkConfig", "CorrespondenceConfig", "TransferConfig",
    "OutputConfig", "Config",
]


@dataclass(frozen=True)
class RenderConfig:
    """Front-view rasterization.

    resolution : int
        Image width and height in pixels (square), default 512.
    margin : float
        Empty border around the mesh, as a fraction of the image, default 0.05.
    """

    resolution: int = 512
    margin: float = 0.05


@dataclass(frozen=True)
class LandmarkConfig:
    """Detection, refinement and correction of the 68 landmarks.

    detector : str
        Registered detector name (``sdm`` built in; others from the ``facedt_usd.detectors``
        entry point group).
    model : str
        Model file for detectors that take one ("" = the detector's default).
    min_confidence : float
        Faces scoring below this are refused with a LandmarkError.
    max_ring : int
        Largest ring searched for a valid pixel when a landmark lands on an empty one.
    correct_eyes_mouth : bool
        Apply the PCA correction of eye and mouth points on the boundary loops.
    correction_blend : float
        In [0, 1]: how far the corrected points are pulled from the PCA placement towards the
        detector's own points along the loop (0 = the paper's pure PCA placement, 1 = the
        detected point snapped onto its arc; see facedt_usd/landmarks/correct.py).
    subset : str
        Which landmarks feed the correspondence: ``"inner"`` (46 points: all but the jaw line,
        the brow tips 17/26, the outer mouth corners 48/54 and the nose-ridge point 29; see
        docs/landmarks.md), ``"all"`` (68).
    try_orientations : bool
        Always search the candidate view directions (not only when the score is low); use it
        when the stage's front direction is unknown.
    """

    detector: str = "sdm"
    model: str = ""
    min_confidence: float = 0.5
    max_ring: int = 64
    correct_eyes_mouth: bool = True
    correction_blend: float = 0.7
    subset: str = "inner"
    try_orientations: bool = False


@dataclass(frozen=True)
class CorrespondenceConfig:
    """Sumner & Popović correspondence phase.

    smoothness_weight, identity_weight : float
        w_S and w_I of the paper (1.0 and 0.001).
    closest_weights : tuple[float, ...]
        Schedule of w_C over the closest-point iterations (paper: 1 → 5000 in four steps).
    normal_angle_deg : float
        Closest-point and triangle-map matches need normals within this angle.
    max_distance : float
        Closest-point matches farther than this (canonical units, face width = 2) are dropped.
    hold_markers : str
        Which landmark pairs stay hard constraints through the closest-point steps:
        ``"authored"`` (default: pairs whose ids were authored on both faces, in the primvar or
        a landmarks JSON; detected pairs are released after the first fit, pulled towards
        where it put them, so the detector's millimetre of noise does not stay baked into the
        fit), ``"all"`` (the paper: every pair held), ``"none"``.
    """

    smoothness_weight: float = 1.0
    identity_weight: float = 0.001
    closest_weights: tuple = (1.0, 500.0, 1000.0, 5000.0)
    normal_angle_deg: float = 90.0
    max_distance: float = 0.1
    hold_markers: str = "authored"


@dataclass(frozen=True)
class TransferConfig:
    """Deformation-gradient transfer.

    sparse_tolerance : float
        Offsets shorter than this fraction of the face size are dropped from sparse shapes.
    solver : str
        ``"auto"`` (the fastest available factorization), ``"cholmod"``, ``"superlu"``.
    """

    sparse_tolerance: float = 1e-5
    solver: str = "auto"


@dataclass(frozen=True)
class OutputConfig:
    """What is written.

    review : bool
        Write the review (``review/``: EXRs, PNGs, the page ``index.html``).
    review_shapes : bool
        Also draw every transferred shape (source and target, front and three-quarter).
    review_tile : int
        Side in pixels of one view in the shape images (64..512), default 160.
    review_disagree : float
        Authored landmarks farther than this fraction of the eye-corner distance from where
        the detector puts them on the same render are marked and reported (0 = no check).
    verify : bool
        Bake the authored shapes in a session layer and compare with the solved points.
    verify_tolerance : float
        Largest allowed difference, as a fraction of the face size.
    """

    review: bool = True
    review_shapes: bool = True
    review_tile: int = 160
    review_disagree: float = 0.1
    verify: bool = True
    verify_tolerance: float = 1e-5


@dataclass(frozen=True)
class Config:
    render: RenderConfig = field(default_factory=RenderConfig)
    landmarks: LandmarkConfig = field(default_factory=LandmarkConfig)
    correspondence: CorrespondenceConfig = field(default_factory=CorrespondenceConfig)
    transfer: TransferConfig = field(default_factory=TransferConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    strict: bool = False

    def to_dict(self) -> dict:
        """Nested plain dict (for the report and provenance)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict | None, base: "Config | None" = None) -> "Config":
        """Overlay ``values`` on ``base`` (default config). Keys: ``"stage.option"`` or nested."""
        base = base or cls()
        flat: dict[str, object] = {}
        for k, v in (values or {}).items():
            if isinstance(v, dict):
                for k2, v2 in v.items():
                    flat[f"{k}.{k2}"] = v2
            else:
                flat[k] = v
        sections = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
        for key, value in flat.items():
            if key == "strict":
                sections["strict"] = bool(value)
                continue
            stage, _, opt = key.partition(".")
            sec = sections.get(stage)
            if not dataclasses.is_dataclass(sec) or opt not in {
                f.name for f in dataclasses.fields(sec)
            }:
                raise UsageError(f"unknown option {key!r}; known: {', '.join(_known(base))}")
            cur = getattr(sec, opt)
            try:
                if isinstance(cur, bool):
                    value = value if isinstance(value, bool) else str(value).lower() in (
                        "1", "true", "yes", "on")
                elif isinstance(cur, tuple):
                    value = tuple(float(x) for x in (
                        value.split(",") if isinstance(value, str) else value))
                else:
                    value = type(cur)(value)
            except (TypeError, ValueError):
                raise UsageError(
                    f"option {key!r} expects a {type(cur).__name__}, got {value!r}") from None
            sections[stage] = dataclasses.replace(sec, **{opt: value})
        cfg = cls(**sections)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise UsageError on out-of-range values."""
        r = self.render
        if not 64 <= r.resolution <= 8192:
            raise UsageError(f"render.resolution must be within 64..8192, got {r.resolution}")
        if not 0 <= r.margin < 0.45:
            raise UsageError(f"render.margin must be within [0, 0.45), got {r.margin}")
        if self.landmarks.subset not in ("inner", "all"):
            raise UsageError("landmarks.subset must be 'inner' or 'all'")
        if not 0.0 <= self.landmarks.correction_blend <= 1.0:
            raise UsageError("landmarks.correction_blend must be within [0, 1], got "
                             f"{self.landmarks.correction_blend}")
        if self.landmarks.max_ring < 1:
            raise UsageError("landmarks.max_ring must be at least 1")
        if self.correspondence.hold_markers not in ("authored", "all", "none"):
            raise UsageError("correspondence.hold_markers must be authored, all or none, got "
                             f"{self.correspondence.hold_markers!r}")
        if not 64 <= self.output.review_tile <= 512:
            raise UsageError(f"output.review_tile must be within 64..512, got "
                             f"{self.output.review_tile}")
        if self.output.review_disagree < 0:
            raise UsageError("output.review_disagree must be >= 0")
        if self.transfer.solver not in ("auto", "cholmod", "superlu"):
            raise UsageError("transfer.solver must be auto, cholmod or superlu")


def _known(cfg: Config) -> list[str]:
    out = ["strict"]
    for f in dataclasses.fields(cfg):
        sec = getattr(cfg, f.name)
        if dataclasses.is_dataclass(sec):
            out += [f"{f.name}.{g.name}" for g in dataclasses.fields(sec)]
    return out
