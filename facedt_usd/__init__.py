"""facedt-usd: fully automatic facial deformation transfer for USD pipelines.

The public entry points are :func:`facedt_usd.api.process` and :func:`facedt_usd.api.validate`;
the console script ``facedt-usd`` is a thin layer over them.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
