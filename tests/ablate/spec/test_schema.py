"""The spec documents itself: every field described, the shipped schema and docs table current,
every shipped spec valid against the schema, and the run-key column true of real run keys."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
import yaml

from ablate.plan.runs import plan
from ablate.spec.field_docs import FIELD_DOCS
from ablate.spec.loading import load_spec
from ablate.spec.schema import (
    FIELDS_BEGIN,
    FIELDS_END,
    field_rows,
    fields_markdown,
    in_run_key,
    schema_text,
    spec_json_schema,
)
from tests.ablate.conftest import fake_study

pytestmark = pytest.mark.fast

ROOT = Path(__file__).resolve().parents[3]
SPECS = ROOT / "specs"


def test_every_field_is_described_and_the_table_names_only_fields() -> None:
    rows = field_rows()
    assert len(rows) > 120 and all(text.strip() for _, _, _, text in rows)
    paths = {path for path, _, _, _ in rows}
    assert set(FIELD_DOCS) - paths == set(), "field_docs names fields that do not exist"
    assert all(text.endswith(("Part of the run key.", "Not part of the run key."))
               for _, _, _, text in rows)  # fmt: skip


def test_the_shipped_schema_and_the_docs_table_are_current() -> None:
    """Regenerate with `ablate schema --out specs/spec.schema.json` and `ablate schema
    --markdown` (pasted between the markers of docs/specs.md)."""
    assert (SPECS / "spec.schema.json").read_text(encoding="utf-8") == schema_text()
    doc = (ROOT / "docs" / "specs.md").read_text(encoding="utf-8")
    section = doc[doc.index(FIELDS_BEGIN) : doc.index(FIELDS_END) + len(FIELDS_END)] + "\n"
    assert section == fields_markdown()


@pytest.mark.parametrize("path", sorted(p.name for p in SPECS.glob("*.yaml")))
def test_every_shipped_spec_file_is_valid_against_the_schema(path: str) -> None:
    jsonschema.validate(yaml.safe_load((SPECS / path).read_text()), spec_json_schema())


def test_the_schema_flags_an_unknown_key_and_a_bad_value() -> None:
    schema = spec_json_schema()
    with pytest.raises(jsonschema.ValidationError, match="trian"):
        jsonschema.validate({"trian": {"epochs": 3}}, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"train": {"epochs": -1}}, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"policy": {"trend": {"injection": "everywhere"}}}, schema)


# (override, what the schema says) for fields of every kind: study-level, policy, protocol.
CHANGES = [
    ("eval.checkpoint=best_k_mean:2", False),
    ("resources.cpus=2", False),
    ("description=another", False),
    ("train.lr=0.0003", True),
    ("eval.episodes=3", True),
    ("policy.trend.gate_bias=-3.0", True),
    ("data.demos=3", True),
]


@pytest.mark.parametrize(("override", "keyed"), CHANGES)
def test_the_run_key_column_is_what_run_keys_do(
    override: str, keyed: bool, fake_benchmark, write_yaml
) -> None:
    spec_path = write_yaml("s.yaml", fake_study(name="keyed"))
    before = [r.run_key for r in plan(load_spec(spec_path))]
    after = [r.run_key for r in plan(load_spec(spec_path, [override]))]
    assert in_run_key(override.split("=")[0]) is keyed
    assert (before != after) is keyed


def test_the_schema_is_json() -> None:
    assert json.loads(schema_text())["title"] == "ablate study spec"
