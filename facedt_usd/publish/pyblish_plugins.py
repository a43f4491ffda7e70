"""pyblish plugins: validate a facedt-usd shot, then extract the transfer (family ``facedt``).

An instance of family ``facedt`` carries in ``instance.data``:

==================  =========================================================================
key                 meaning
==================  =========================================================================
``facedtStage``     the shot: a file path or a ``Usd.Stage`` (required)
``facedtOutdir``    the output folder (default: ``<context.data["stagingDir"]>/<instance
                    name>``, else a fresh temporary folder)
``facedtSource``    source prim path (default: the shot's FaceDTJob prim)
``facedtTargets``   list of target prim paths (default: the job prim)
``facedtOptions``   ``{"stage.option": value}`` config overrides, e.g.
                    ``{"output.input_path": "absolute"}`` when the publish moves the folder
``facedtLandmarks`` ``{"/prim": [68 vertex ids]}`` landmark overrides
``facedtSeeds``     ``{"/prim": {"nose_tip": 1234, "eye_right": [x, y, z], ...}}`` two to five
                    seed points per face that start the detector on a face it refuses
==================  =========================================================================

:class:`ValidateFaceDTShot` (``ValidatorOrder``) runs :func:`facedt_usd.api.validate` and fails on
an error or on error-level findings, so pyblish stops before any extraction.
:class:`ExtractFaceDTTransfer` (``ExtractorOrder``) runs :func:`facedt_usd.api.process` and
records ``facedtReport`` (the report.json document), ``facedtOutputs`` (absolute path of every
output by key) and appends the wrapper and the delta to ``instance.data["files"]``. A failed run
raises the :class:`~facedt_usd.errors.FaceDTError` (pyblish records it on the instance) after
leaving ``report.json`` in the output folder. :func:`register` registers both with pyblish.
"""

from __future__ import annotations

import os
import tempfile

import pyblish.api

__all__ = ["ValidateFaceDTShot", "ExtractFaceDTTransfer", "register", "deregister", "PLUGINS"]

FAMILY = "facedt"


def _job_args(instance) -> dict:
    data = instance.data
    if "facedtStage" not in data:
        raise KeyError(f"instance {instance.name!r} has no facedtStage (the shot to transfer)")
    return {"source": data.get("facedtSource"), "targets": data.get("facedtTargets"),
            "options": data.get("facedtOptions"), "landmarks": data.get("facedtLandmarks"),
            "seeds": data.get("facedtSeeds")}


class ValidateFaceDTShot(pyblish.api.InstancePlugin):
    """The shot names a source with blend shapes and usable targets (facedt-usd validate)."""

    order = pyblish.api.ValidatorOrder
    families = [FAMILY]
    label = "facedt-usd: validate shot"

    def process(self, instance):
        from facedt_usd import api

        report = api.validate(instance.data["facedtStage"], **_job_args(instance))
        instance.data["facedtValidation"] = report.to_dict()
        errors = [f for f in report.findings if f.severity == "error"]
        for f in report.findings:
            self.log.info("%s", f)
        if errors:
            raise ValueError(f"{len(errors)} error(s) in the shot; first: {errors[0]}")


class ExtractFaceDTTransfer(pyblish.api.InstancePlugin):
    """Transfer the source's expressions onto the targets (facedt-usd process)."""

    order = pyblish.api.ExtractorOrder
    families = [FAMILY]
    label = "facedt-usd: extract transfer"

    def process(self, instance):
        from facedt_usd import api

        outdir = instance.data.get("facedtOutdir")
        if not outdir:
            base = instance.context.data.get("stagingDir") or tempfile.mkdtemp(prefix="facedt-")
            outdir = os.path.join(base, instance.name)
        instance.data["facedtOutdir"] = outdir

        def progress(stage, done, total, message=""):
            if done == 0 or done >= total:
                self.log.debug("%s %d/%d %s", stage, done, total, message)

        report = api.process(instance.data["facedtStage"], outdir, **_job_args(instance),
                             progress=progress)
        outputs = {k: report.path(k) for k, v in report.outputs.items() if isinstance(v, str)}
        instance.data["facedtReport"] = report.to_dict()
        instance.data["facedtOutputs"] = outputs
        instance.data.setdefault("files", []).extend([outputs["wrapper"], outputs["delta"]])
        self.log.info("wrote %s", outputs["wrapper"])


PLUGINS = (ValidateFaceDTShot, ExtractFaceDTTransfer)


def register() -> None:
    """Register both plugins with pyblish."""
    for plugin in PLUGINS:
        pyblish.api.register_plugin(plugin)


def deregister() -> None:
    for plugin in PLUGINS:
        pyblish.api.deregister_plugin(plugin)
