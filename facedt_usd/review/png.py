"""Image files through OpenImageIO (PNG, multi-part EXR), each written whole or not at all.

The bytes depend on the pixels only (OpenImageIO's ``DateTime`` is blanked; ``Software`` names
the OpenImageIO version, constant for an install).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from facedt_usd.errors import AuthoringError
from facedt_usd.outputs import replacing

__all__ = ["write_png", "write_image"]

_PNG_FILTER_SUB = 0x10  # libpng's PNG_FILTER_SUB flag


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
    write_image(path, [spec], [px], "PNG")


def write_image(path, specs: list, pixels: list, kind: str) -> None:
    """Write one image per spec (a multi-part file for several: declared at open, then
    appended), whole or not at all (:func:`facedt_usd.outputs.replacing`).

    specs : list of oiio.ImageSpec; pixels : list of (H, W, C) arrays matching them.
    Raises AuthoringError naming ``path`` when OpenImageIO cannot write it.
    """
    with replacing(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise AuthoringError(f"OpenImageIO has no {kind} writer: {oiio.geterror()}",
                                 prim=str(path))
        ok = out.open(tmp, specs) if len(specs) > 1 else out.open(tmp, specs[0])
        for k, (spec, px) in enumerate(zip(specs, pixels)):
            if ok and k:
                ok = out.open(tmp, spec, "AppendSubimage")
            ok = ok and out.write_image(np.ascontiguousarray(px))
        err = out.geterror()
        ok = out.close() and ok
        if not ok:
            raise AuthoringError(f"could not write the {kind}: {err or out.geterror()}",
                                 prim=str(path))
