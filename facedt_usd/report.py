"""Report of one run -> ``report.json`` (deterministic) and ``timings.json`` (wall times).

The document's layout is declared once, here: :data:`SECTIONS` lists the top-level sections in
order and :meth:`Report.to_dict` writes exactly those; the JSON Schema shipped as package data
(``facedt_usd/schemas/report.schema.json``, :func:`schema`) describes each of them and the tests
validate every report the suite produces against it. ``schema_version`` is bumped whenever a
key changes meaning or goes away (adding an optional key does not bump it).

``status`` says how the run ended: ``ok``, ``failed`` (an error; ``error`` holds it),
``cancelled`` (the API's ``cancel``) or ``interrupted`` (SIGINT / KeyboardInterrupt). Paths in
the report are relative to the output folder (``validate``, which has none, keeps the stage path
as given).

Timings: every figure in seconds is named ``*_s`` (or lives in a ``timings`` block). They are
kept out of ``report.json`` so that the same input gives the same bytes, and written to
``timings.json`` in the same tree shape (``stages``: wall time per pipeline stage; ``targets``:
the per-target ``*_s`` figures at the path they would have had in the report).

Findings are problems that did not stop the run (a landmark left uncorrected, a piece left
unmatched...). Each has a severity (``info``, ``warning``, ``error``), the prim it concerns and a
message. ``--strict`` turns warnings into a :class:`~facedt_usd.errors.StrictError`.
"""

from __future__ import annotations

import json
import os
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import ClassVar

import numpy as np

from facedt_usd import __version__
from facedt_usd.outputs import write_json

__all__ = ["SECTIONS", "SCHEMA_VERSION", "STATUSES", "Finding", "Report", "schema", "schema_path",
           "write_json_atomic"]

SCHEMA_VERSION = 1
"""Version of the report.json layout (``schema_version`` in the document)."""

SEVERITIES = ("info", "warning", "error")
STATUSES = ("ok", "failed", "cancelled", "interrupted")


def schema_path() -> Path:
    """report.schema.json: the package data ``facedt_usd.schemas`` of an installed wheel, else
    the repository's top-level ``schemas/`` (editable install, source checkout)."""
    here = Path(__file__).resolve().parent
    candidates = [here / "schemas"]
    try:
        candidates.append(Path(str(resources.files("facedt_usd.schemas"))))
    except (ModuleNotFoundError, TypeError, ValueError):
        pass
    candidates.append(here.parent / "schemas")
    for d in candidates:
        if (d / "report.schema.json").is_file():
            return d / "report.schema.json"
    raise FileNotFoundError("report.schema.json is not installed: reinstall facedt-usd")


def schema() -> dict:
    """The JSON Schema (draft 2020-12) of report.json, as shipped with the package."""
    return json.loads(schema_path().read_text(encoding="utf-8"))


def _is_timing(key: str) -> bool:
    return key == "timings" or key.endswith("_s")


def _split_timings(obj):
    """(obj without timing keys, the timing keys in the same tree shape or None)."""
    if not isinstance(obj, dict):
        return obj, None
    kept, times = {}, {}
    for k, v in obj.items():
        if _is_timing(str(k)):
            times[k] = v
            continue
        kept[k], t = _split_timings(v)
        if t:
            times[k] = t
    return kept, (times or None)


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
    ("schema_version", "version of this layout (SCHEMA_VERSION)"),
    ("tool", "always \"facedt-usd\""),
    ("version", "the facedt-usd version that wrote the report"),
    ("command", "process, landmarks or validate"),
    ("status", "how the run ended: ok, failed, cancelled, interrupted"),
    ("exit_code", "the process exit code of the run (0 on success)"),
    ("error", "null, or what stopped the run: error, exit_code, stage, prim, message"),
    ("inputs", "stage, source, targets, up_axis, meters_per_unit, job_prim, source_shapes, "
               "seeds (when given)"),
    ("outputs", "wrapper, delta, input, contact_sheet, verify, validation_errors"),
    ("config", "the resolved config (every stage's options)"),
    ("faces", "per face prim: landmarks, view, confidence, review images"),
    ("targets", "per target prim: correspondence, pieces, shapes"),
    ("findings", "problems that did not stop the run: severity, prim, message, stage"),
)
"""The report's top-level sections, in order, each with what it holds: the one declaration of the
document's layout (:meth:`Report.to_dict` writes exactly these keys; the schema's top level
lists the same)."""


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
    status: str = "ok"
    output_dir: ClassVar[str] = ""  # set per run by the API; not part of the document

    def path(self, key: str) -> str:
        """Absolute path of ``outputs[key]`` (the document holds paths relative to the output
        folder)."""
        return os.path.join(self.output_dir, self.outputs[key])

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
        if name == "schema_version":
            return SCHEMA_VERSION
        if name == "tool":
            return "facedt-usd"
        if name == "version":
            return __version__
        if name == "findings":
            return [asdict(f) for f in self.findings]
        if name == "targets":
            return _split_timings(self.targets)[0]
        return getattr(self, name)

    def to_dict(self) -> dict:
        """The report.json document (no timings: see :meth:`timings_dict`)."""
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")
        return _jsonable({name: self._section(name) for name, _ in SECTIONS})

    def timings_dict(self) -> dict:
        """The timings.json document: ``stages`` (seconds per pipeline stage) and ``targets``
        (every ``*_s`` figure of the targets section, at its report path)."""
        return _jsonable({"schema_version": SCHEMA_VERSION, "command": self.command,
                          "stages": {k: round(v, 4) for k, v in self.timings.items()},
                          "targets": _split_timings(self.targets)[1] or {}})

    def write(self, path: str) -> str:
        write_json(path, self.to_dict())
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
    """Write ``data`` (made JSON-ready) through a temporary file and rename (umask permissions)."""
    write_json(path, _jsonable(data))
