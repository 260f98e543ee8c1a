"""generated/ is what derive/ writes, and writing it again changes nothing."""

import json
import pathlib

from derive import codegen

GENERATED = pathlib.Path(__file__).resolve().parent.parent / "generated"


def test_generated_files_are_up_to_date_with_derive():
    expected = codegen.generated_files()
    stale = [name for name, text in expected.items() if (GENERATED / name).read_text() != text]
    assert not stale, f"generated/ is stale with respect to derive/ ({stale}): run `make derive`"


def test_manifest_names_the_sources_and_versions():
    manifest = json.loads((GENERATED / "manifest.json").read_text())
    assert manifest["derive_sha256"] == codegen.source_hash()
    assert manifest["sympy"] == "1.14.0" and manifest["casadi"] == "3.8.2"


def test_writing_twice_changes_nothing(tmp_path):
    first = codegen.write(tmp_path)
    assert sorted(first) == sorted(codegen.generated_files())
    assert codegen.write(tmp_path) == []


def test_a_change_in_derive_changes_the_hash(tmp_path, monkeypatch):
    copy = tmp_path / "derive"
    copy.mkdir()
    for path in codegen.DERIVE_DIR.glob("*.py"):
        (copy / path.name).write_bytes(path.read_bytes())
    monkeypatch.setattr(codegen, "DERIVE_DIR", copy)
    monkeypatch.setattr(codegen, "ROOT", tmp_path)
    before = codegen.source_hash()
    (copy / "parameters.py").write_text((copy / "parameters.py").read_text() + "\n# edited\n")
    assert codegen.source_hash() != before
