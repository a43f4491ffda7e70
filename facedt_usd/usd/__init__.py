"""The only package that imports pxr: read a shot into a :class:`facedt_usd.job.Job`, author
the results back as USD layers, and check them with Pixar's own evaluation and validators.

Importing it registers the project's codeless schema (``schemas/``) before any stage opens.
"""

from facedt_usd.usd.schema import register as _register_schema

_register_schema()

from facedt_usd.usd.author import write_landmarks_only, write_outputs  # noqa: E402
from facedt_usd.usd.check import OUTPUT_RULES, verify_outputs  # noqa: E402
from facedt_usd.usd.read import inspect_job, open_stage, read_job  # noqa: E402
from facedt_usd.usd.rules import STAGE_RULES  # noqa: E402

__all__ = [
    "open_stage", "read_job", "inspect_job", "write_outputs", "write_landmarks_only",
    "verify_outputs", "OUTPUT_RULES", "STAGE_RULES",
]
