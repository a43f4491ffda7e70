"""Old import path of :mod:`facedt_usd.transfer.driver`, kept for one merge cycle (other
branches' pipeline.py import ``transfer_shapes`` from here); import from
:mod:`facedt_usd.transfer` instead."""

from facedt_usd.transfer.driver import transfer_shapes  # noqa: F401
