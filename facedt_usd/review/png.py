"""PNG writing through OpenImageIO: temporary file in the same folder, then ``os.replace``.

The bytes depend on the pixels only (OpenImageIO's ``DateTime`` is blanked; ``Software`` names
the OpenImageIO version, constant for an install).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from facedt_usd.errors import AuthoringError

__all__ = ["write_png", "default_mode"]

_PNG_FILTER_SUB = 0x10  # libpng's PNG_FILTER_SUB flag


def default_mode(path) -> None:
    """Give a mkstemp file (0600) the permissions a plain ``open`` would (0666 & ~umask)."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


def write_png(path, rgb: np.ndarray, compression: int = 3) -> None:
    """Write (H, W, 3) or (H, W, 4) uint8 as PNG.

    Raises AuthoringError (naming the file) when OpenImageIO cannot write it.
    """
    path = Path(path)
    px = np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8))
    if px.ndim != 3 or px.shape[2] not in (3, 4):
        raise AuthoringError(f"PNG needs (H, W, 3|4) uint8, got {px.shape}", prim=str(path))
    h, w, c = px.shape
    spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
    spec.attribute("DateTime", "")
    spec.attribute("png:compressionLevel", int(compression))
    # one fixed row filter (SUB) instead of libpng's per-row choice: twice as fast to write,
    # about 10 % larger (measured on the shape images)
    spec.attribute("png:filter", _PNG_FILTER_SUB)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise AuthoringError(f"OpenImageIO has no PNG writer: {oiio.geterror()}",
                                 prim=str(path))
        ok = out.open(tmp, spec) and out.write_image(px)
        err = out.geterror()
        ok = out.close() and ok
        if not ok:
            raise AuthoringError(f"could not write the PNG: {err or out.geterror()}",
                                 prim=str(path))
        default_mode(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
