"""Publish integrations of facedt-usd.

:mod:`facedt_usd.publish.pyblish_plugins` holds a pyblish plugin pair (validate, extract) for
instances of family ``facedt``; it needs the optional extra ``pip install 'facedt-usd[pyblish]'``.
The plain-Python hook is :func:`facedt_usd.api.process` itself. See docs/publish.md.
"""
