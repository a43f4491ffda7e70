"""The one exception tree of facedt-usd.

Every error the tool raises on purpose is a :class:`FaceDTError`. Each subclass carries the exit
code the CLI returns for it, and its message starts with the prim path (or file) it concerns, so a
publish hook can act on the code and a TD can act on the message. Any other exception escaping the
library is a bug (exit code 1, with traceback).

Exit codes
----------
====  ==========================  ==========================================================
code  class                       meaning
====  ==========================  ==========================================================
0     (success)                   everything done, no findings at error level
1     (bug)                       an unexpected exception: please report it with the traceback
2     UsageError                  bad command line or options
3     InputError                  the input file cannot be opened or is not a USD stage
4     JobError                    the job is ambiguous or names prims that do not exist
4     LandmarkIdsError            given landmark ids are malformed (primvar, JSON, overrides)
5     MeshError                   a mesh has no usable geometry (no triangles, bad indices...)
6     LandmarkError               no face found, or landmarks below the confidence threshold
7     CorrespondenceError         the correspondence phase failed (too few markers, no overlap)
8     TransferError               the transfer solve failed (singular system, non-finite result)
9     AuthoringError              output could not be written or failed its evaluation check
10    StrictError                 ``--strict``: a non-fatal finding was promoted to an error
11    (batch)                     ``batch``: at least one shot failed (see batch_summary.json)
12    SubmitError                 ``farm --submit``: the farm scheduler did not take the job
13    CancelledError              the API caller's ``cancel`` was set (never from the CLI)
130   (interrupted)               SIGINT / KeyboardInterrupt (143: SIGTERM, from the CLI)
====  ==========================  ==========================================================
"""

from __future__ import annotations


class FaceDTError(Exception):
    """Root of every deliberate facedt-usd error.

    Parameters
    ----------
    message : str
        What went wrong and what to do about it.
    prim : str, optional
        The prim path (or file path) the error concerns; it is prefixed to the message.
    stage : str, optional
        The pipeline stage that raised it (``read``, ``raster``, ``landmarks``...).
    """

    exit_code = 1
    stage_name = "facedt"

    def __init__(self, message: str, prim: str | None = None, stage: str | None = None):
        self.prim = prim
        self.stage = stage or self.stage_name
        self.detail = message
        text = f"{prim}: {message}" if prim else message
        super().__init__(text)

    def to_dict(self) -> dict:
        """JSON-ready description used by the report."""
        return {
            "error": type(self).__name__,
            "exit_code": self.exit_code,
            "stage": self.stage,
            "prim": self.prim,
            "message": self.detail,
        }


class UsageError(FaceDTError):
    """Bad command line or option values."""

    exit_code = 2
    stage_name = "options"


class InputError(FaceDTError):
    """The input file is missing, unreadable or not a USD stage."""

    exit_code = 3
    stage_name = "read"


class JobError(FaceDTError):
    """The job is ambiguous, or names prims that do not exist or have the wrong type."""

    exit_code = 4
    stage_name = "job"


class LandmarkIdsError(JobError):
    """Landmark vertex ids given to the tool (the ``primvars:facedt:landmarks`` primvar, a
    landmarks JSON, API overrides) are malformed: wrong count or type, fractional, out of range."""

    stage_name = "landmarks"


class MeshError(FaceDTError):
    """A mesh has no usable geometry (no triangles, indices out of range, non-finite points)."""

    exit_code = 5
    stage_name = "mesh"


class LandmarkError(FaceDTError):
    """No face was found, or the landmark confidence is below the threshold."""

    exit_code = 6
    stage_name = "landmarks"


class CorrespondenceError(FaceDTError):
    """The correspondence phase could not map the source onto the target."""

    exit_code = 7
    stage_name = "correspondence"


class TransferError(FaceDTError):
    """The deformation-transfer solve failed."""

    exit_code = 8
    stage_name = "transfer"


class AuthoringError(FaceDTError):
    """The output layers could not be written, or failed the post-authoring evaluation check."""

    exit_code = 9
    stage_name = "author"


class StrictError(FaceDTError):
    """``--strict`` promoted a non-fatal finding to an error."""

    exit_code = 10
    stage_name = "report"


class SubmitError(FaceDTError):
    """``farm --submit``: no farm scheduler answered, or it refused the job spec."""

    exit_code = 12
    stage_name = "submit"


class CancelledError(FaceDTError):
    """The caller of :func:`facedt_usd.api.process` (or ``landmarks``) set its ``cancel``; the
    run stopped between two stages, wrote nothing at the final names and a report with
    ``status: "cancelled"``."""

    exit_code = 13
    stage_name = "cancel"


#: one code per class; subclasses (LandmarkIdsError) share their parent's code
EXIT_CODES = {
    cls.__name__: cls.exit_code
    for cls in (
        UsageError,
        InputError,
        JobError,
        MeshError,
        LandmarkError,
        CorrespondenceError,
        TransferError,
        AuthoringError,
        StrictError,
        SubmitError,
        CancelledError,
    )
}
