"""Old import path of :mod:`facedt_usd.transfer.correspondence`, kept for one merge cycle
(other branches' pipeline.py import ``align_similarity`` from here); import from
:mod:`facedt_usd.transfer` instead."""

from facedt_usd.transfer.correspondence import align_similarity, build_correspondence  # noqa: F401
