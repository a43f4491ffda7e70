import json

from pxr import Plug, Usd

from facedt_usd.usd import schema


def test_register_is_idempotent_and_types_are_known():
    schema.register()
    schema.register()
    assert Plug.Registry().GetPluginWithName("facedtUsd") is not None
    stage = Usd.Stage.CreateInMemory()
    job = stage.DefinePrim("/Job", "FaceDTJob")
    assert job.IsA(Usd.Typed)
    names = set(job.GetPropertyNames())
    assert {"facedt:source", "facedt:targets", "facedt:front", "facedt:options",
            "facedt:schemaVersion"} <= names
    tokens = job.GetAttribute("facedt:front").GetMetadata("allowedTokens")
    assert list(tokens) == list(schema.FRONT_TOKENS)
    mesh = stage.DefinePrim("/M", "Mesh")
    assert mesh.ApplyAPI(schema.CORRESPONDENCE_API)
    assert mesh.HasAPI(schema.CORRESPONDENCE_API)
    lm = mesh.GetAttribute("primvars:facedt:landmarks")
    assert lm and lm.GetMetadata("interpolation") == "constant"
    assert mesh.GetAttribute("primvars:facedt:closestSourceVertex").GetMetadata(
        "interpolation") == "vertex"
    assert mesh.GetRelationship("facedt:correspondence:source")


def test_generated_files_in_sync_with_schema(tmp_path):
    d = schema.schema_dir()
    schema.generate(d / "schema.usda", tmp_path)
    assert (tmp_path / "generatedSchema.usda").read_text() == \
        (d / "generatedSchema.usda").read_text(), "run python -m facedt_usd.usd.schema --regenerate"
    assert json.loads((tmp_path / "plugInfo.json").read_text()) == \
        json.loads((d / "plugInfo.json").read_text())
    assert "@PLUG_INFO" not in (d / "plugInfo.json").read_text()
