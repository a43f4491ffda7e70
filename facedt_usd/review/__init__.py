"""The run's review (the only OpenImageIO user): a multi-part EXR and landmark PNGs per face,
a contact sheet, an image per transferred shape, and the page ``review/index.html``.

:func:`write_run_review` writes all of it after a run; :func:`write_failure_review` the image
and page of a face the landmark stage refused. See docs/review.md.
"""

from facedt_usd.review.exr import read_face_review, write_face_review
from facedt_usd.review.run import authored_disagreement, write_failure_review, write_run_review
from facedt_usd.review.thumbnail import (
    COLOURS,
    LEGEND,
    draw_landmarks,
    landmark_classes,
    write_contact_sheet,
    write_failure_image,
    write_thumbnail,
)

__all__ = [
    "write_run_review", "write_failure_review", "authored_disagreement",
    "write_face_review", "read_face_review", "write_thumbnail", "write_contact_sheet",
    "write_failure_image", "draw_landmarks", "landmark_classes", "COLOURS", "LEGEND",
]
