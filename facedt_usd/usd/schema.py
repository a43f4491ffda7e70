"""The project's codeless USD schema: location, registration and regeneration.

``schemas/`` (shipped as the package data ``facedt_usd.schemas``) holds ``schema.usda`` (the
source), ``generatedSchema.usda`` and ``plugInfo.json`` (both produced by ``usdGenSchema`` with its
build placeholders replaced). :func:`register` loads it into Plug's registry; it is called when
``facedt_usd.usd`` is imported, before any stage is opened.

Regenerate after editing schema.usda::

    python -m facedt_usd.usd.schema --regenerate
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from facedt_usd.errors import FaceDTError, JobError

__all__ = [
    "SCHEMA_VERSION", "JOB_TYPE", "CORRESPONDENCE_API", "FRONT_TOKENS", "schema_dir",
    "register", "generate", "is_registered", "check_schema_version",
]

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
JOB_TYPE = "FaceDTJob"
CORRESPONDENCE_API = "FaceDTCorrespondenceAPI"
FRONT_TOKENS = ("", "+X", "-X", "+Y", "-Y", "+Z", "-Z")

_registered = False


def check_schema_version(version, where: str) -> int:
    """Accept data written with facedt schema ``version`` (None = not authored: current).

    Older versions are read (every older field is still understood) with an info note; a newer
    one means the data was written by a newer facedt-usd whose fields this one may misread.

    Parameters
    ----------
    version : int or None
    where : str, the prim path or layer it was read from (named in the message)

    Returns
    -------
    int, the version the data is read as.

    Raises
    ------
    JobError
        ``version`` is newer than :data:`SCHEMA_VERSION`, or not an integer.
    """
    if version is None:
        return SCHEMA_VERSION
    try:
        v = int(version)
    except (TypeError, ValueError):
        raise JobError(f"facedt:schemaVersion {version!r} is not an integer; fix or remove it",
                       prim=where) from None
    if v > SCHEMA_VERSION:
        raise JobError(f"was written with facedt schema version {v} but this facedt-usd reads "
                       f"versions up to {SCHEMA_VERSION}: upgrade facedt-usd "
                       "(pip install -U facedt-usd)", prim=where)
    if v < SCHEMA_VERSION:
        log.info("%s: facedt schema version %d (older than %d), read with the current rules",
                 where, v, SCHEMA_VERSION)
    return v


def schema_dir() -> Path:
    """The folder holding schema.usda, generatedSchema.usda and plugInfo.json.

    The installed package data ``facedt_usd.schemas`` when present, else the repository's
    top-level ``schemas/`` (a source checkout run without installation).
    """
    candidates = [Path(__file__).resolve().parents[1] / "schemas"]  # installed wheel
    try:
        from importlib.resources import files

        candidates.append(Path(str(files("facedt_usd.schemas"))))  # editable (package-dir)
    except (ModuleNotFoundError, TypeError, ValueError):
        pass
    candidates.append(Path(__file__).resolve().parents[2] / "schemas")  # source checkout
    for d in candidates:
        if (d / "plugInfo.json").is_file():
            return d
    raise FaceDTError(
        "the facedt schema files (schemas/plugInfo.json) are not installed: reinstall the "
        "package (pip install facedt-usd) or run from a full source checkout"
    )


def register() -> None:
    """Register the codeless schema with Plug (idempotent).

    Must run before the first stage is opened in the process, so that ``FaceDTJob`` and
    ``FaceDTCorrespondenceAPI`` are known types.
    """
    global _registered
    if _registered:
        return
    from pxr import Plug, Usd

    if not is_registered():
        path = schema_dir()
        Plug.Registry().RegisterPlugins(str(path))
        log.debug("registered facedt schema from %s", path)
    if Usd.SchemaRegistry.GetTypeFromSchemaTypeName(JOB_TYPE).typeName == "":
        raise FaceDTError(
            f"the facedt schema at {schema_dir()} did not register (a stage was opened with "
            "another facedtUsd plugin first?): import facedt_usd.usd before opening stages"
        )
    _registered = True


def is_registered() -> bool:
    """True when Plug already knows the facedtUsd plugin."""
    from pxr import Plug

    return Plug.Registry().GetPluginWithName("facedtUsd") is not None


def _fix_plug_info(text: str) -> str:
    """Replace usdGenSchema's build placeholders: the plugin is a resource folder itself."""
    data = json.loads("\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#")))
    for plugin in data["Plugins"]:
        plugin["LibraryPath"] = ""
        plugin["ResourcePath"] = "."
        plugin["Root"] = "."
    return json.dumps(data, indent=4, sort_keys=True) + "\n"


def generate(schema_usda: str | os.PathLike, outdir: str | os.PathLike) -> None:
    """Run usdGenSchema on ``schema_usda`` into ``outdir`` (generatedSchema.usda, plugInfo.json).

    Runs in a subprocess because usdGenSchema sets environment variables before importing pxr.
    """
    import pxr.Usd

    script = Path(pxr.Usd.__file__).resolve().parent / "usdGenSchema.py"
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        res = subprocess.run(
            [sys.executable, str(script), "-q", str(Path(schema_usda).resolve()), tmp],
            capture_output=True, text=True, cwd=tmp,
        )
        if res.returncode != 0:
            raise FaceDTError(f"usdGenSchema failed: {res.stderr.strip()}")
        gen = (Path(tmp) / "generatedSchema.usda").read_text()
        plug = _fix_plug_info((Path(tmp) / "plugInfo.json").read_text())
    (outdir / "generatedSchema.usda").write_text(gen)
    (outdir / "plugInfo.json").write_text(plug)


if __name__ == "__main__":  # pragma: no cover - maintenance command
    if "--regenerate" in sys.argv:
        src = Path(__file__).resolve().parents[2] / "schemas"
        generate(src / "schema.usda", src)
        sys.stdout.write(f"regenerated {src}\n")
