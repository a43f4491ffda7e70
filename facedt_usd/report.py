"""Report of one run: inputs, findings, per-face and per-shape figures, timings -> JSON.

Findings are problems that did not stop the run (a landmark left uncorrected, a piece left
unmatched...). Each has a severity (``info``, ``warning``, ``error``), the prim it concerns and a
message. ``--strict`` turns warnings into a :class:`~facedt_usd.errors.StrictError`.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["SECTIONS", "Finding", "Report", "write_json_atomic"]

SEVERITIES = ("info", "warning", "error")


@dataclass(frozen=True)
class Finding:
    """A problem that did not stop the run."""

    severity: str
    prim: str
    message: str
    stage: str = ""

    def __post_init__(self):
        if self.severity not in SEVERITIES:
            raise ValueError(f"severity must be one of {SEVERITIES}, got {self.severity!r}")

    def __str__(self) -> str:
        return f"[{self.severity}] {self.prim}: {self.message}"


SECTIONS: tuple[tuple[str, str], ...] = (
    ("tool", "always \"facedt-usd\""),
    ("command", "process, landmarks or validate"),
    ("exit_code", "the process exit code of the run (0 on success)"),
    ("error", "null, or the error that stopped the run: error, exit_code, stage, prim, message"),
    ("inputs", "stage, source, targets, up_axis, meters_per_unit, job_prim, source_shapes"),
    ("outputs", "wrapper, delta, contact_sheet, verify, validation_errors"),
    ("config", "the resolved config (every stage's options)"),
    ("faces", "per face prim: landmarks, view, confidence, review images"),
    ("targets", "per target prim: correspondence, pieces, shapes"),
    ("findings", "problems that did not stop the run: severity, prim, message, stage"),
    ("timings", "wall time per pipeline stage, seconds"),
)
"""The report's top-level sections, in order, each with what it holds: the one declaration of the
document's layout (:meth:`Report.to_dict` writes exactly these keys)."""



@dataclass
class Report:
    """Mutable run report; :meth:`to_dict` is JSON-ready (the sections of :data:`SECTIONS`)."""

    command: str = "process"
    inputs: dict = field(default_factory=dict)
    outputs: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    faces: dict = field(default_factory=dict)
    targets: dict = field(default_factory=dict)
    findings: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    error: dict | None = None
    exit_code: int = 0

    def add(self, severity: str, prim: str, message: str, stage: str = "") -> Finding:
        f = Finding(severity, prim, message, stage)
        self.findings.append(f)
        return f

    @contextmanager
    def timed(self, stage: str):
        """Accumulate wall time of a block under ``timings[stage]`` (seconds)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[stage] = self.timings.get(stage, 0.0) + time.perf_counter() - t0

    def warnings(self) -> list:
        return [f for f in self.findings if f.severity in ("warning", "error")]

    def _section(self, name: str):
        if name == "tool":
            return "facedt-usd"
        if name == "findings":
            return [asdict(f) for f in self.findings]
        if name == "timings":
            return {k: round(v, 4) for k, v in self.timings.items()}
        return getattr(self, name)

    def to_dict(self) -> dict:
        return _jsonable({name: self._section(name) for name, _ in SECTIONS})

    def write(self, path: str) -> str:
        write_json_atomic(path, self.to_dict())
        return path


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json_atomic(path: str, data: dict) -> None:
    """Write ``data`` as indented, key-sorted JSON through a temporary file and rename."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(_jsonable(data), fh, indent=2, sort_keys=True)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
