"""Review images: a multi-part EXR per face and PNG thumbnails (the only OpenImageIO user).

:func:`write_face_review` writes both for one :class:`~facedt_usd.landmarks.locate.LandmarkResult`;
:func:`write_contact_sheet` tiles thumbnails into one PNG.
"""

from facedt_usd.review.exr import read_face_review, write_face_review
from facedt_usd.review.thumbnail import (
    COLOURS,
    draw_landmarks,
    landmark_classes,
    write_contact_sheet,
    write_thumbnail,
)

__all__ = [
    "write_face_review", "read_face_review", "write_thumbnail", "write_contact_sheet",
    "draw_landmarks", "landmark_classes", "COLOURS",
]
