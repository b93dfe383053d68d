"""The JSON Schema of a spec file (`ablate schema`) and the field reference of docs/specs.md.

Built from the models (types, defaults, ranges) and ablate.spec.field_docs (what each field
means); whether a field is part of the run key follows ablate.plan.runs.identity, stated here
as RUN_KEY_ROOTS / NOT_IN_RUN_KEY and checked against real run keys by the tests. The schema is
of a *file*: ``extends`` and ``sweeps`` (read before validation) are allowed, and nothing is
required, since a file that extends a base may leave every field to it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

from ablate.spec.field_docs import FIELD_DOCS
from ablate.spec.models import StudySpec
from ablate.spec.sweeps import _Sweeps

# Roots whose values a run's identity holds (ablate.plan.runs.identity), and the exceptions.
RUN_KEY_ROOTS = ("benchmark", "tasks", "training", "seeds", "policy", "train", "data", "eval")
NOT_IN_RUN_KEY = ("train.num_threads", "train.seed", "eval.checkpoint", "eval.record")
KEYED, UNKEYED = "Part of the run key.", "Not part of the run key."


def in_run_key(path: str) -> bool:
    """Whether changing the field at ``path`` changes the run keys of the runs it reaches."""
    if path.startswith("variants[].diff"):
        return path != "variants[].diff"  # a diff's keys are policy/train/data keys
    if path.startswith("sweeps[]."):  # what a sweep sets becomes its variants' diffs
        return path.split(".")[1] in ("path", "values", "product")
    root = path.split(".")[0]
    excluded = any(path == p or path.startswith(p + ".") for p in NOT_IN_RUN_KEY)
    return root in RUN_KEY_ROOTS and not excluded


def spec_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a spec file, every field described."""
    schema = StudySpec.model_json_schema()
    defs: dict[str, Any] = schema.setdefault("$defs", {})
    _describe(schema, defs)
    sweeps = _Sweeps.model_json_schema()
    defs.update(sweeps.pop("$defs", {}))
    props = schema["properties"]
    props["sweeps"] = sweeps["properties"]["sweeps"] | {"description": _doc("sweeps")}
    _describe({"properties": {"sweeps": props["sweeps"]}}, defs)
    props["extends"] = {
        "anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}}],
        "description": _doc("extends") + " " + UNKEYED,
    }
    schema.pop("required", None)  # `extends:` may supply any of them
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        **schema,
        "title": "ablate study spec",
    }


def _doc(path: str) -> str:
    try:
        return FIELD_DOCS[path]
    except KeyError:
        raise KeyError(
            f"spec field {path!r} has no description in ablate.spec.field_docs"
        ) from None


def _resolve(node: dict[str, Any], defs: dict[str, Any]) -> dict[str, Any] | None:
    """The object schema ``node`` stands for ($ref, optional, list item), or None."""
    if "$ref" in node:
        return defs[node["$ref"].split("/")[-1]]
    for key in ("anyOf", "allOf", "oneOf"):
        for alt in node.get(key, []):
            found = _resolve(alt, defs)
            if found is not None:
                return found
    if node.get("type") == "object" and "properties" in node:
        return node
    return None


def _fields(
    node: dict[str, Any], prefix: str, defs: dict[str, Any], above: frozenset[int] = frozenset()
) -> Iterator[tuple[str, dict[str, Any]]]:
    """(path, field schema) of every field below ``node``, depth first in the schema's order;
    a field is yielded before its own fields. ``above``: the models on the way (a cycle guard)."""
    props = node.get("properties", {})
    if id(props) in above:
        return
    above = above | {id(props)}
    for name, field in props.items():
        path = f"{prefix}{name}"
        yield path, field
        item = _array_item(field)
        target = _resolve(item, defs) if item is not None else _resolve(field, defs)
        if target is not None and path != "search.space":
            yield from _fields(
                target, f"{path}[]." if item is not None else f"{path}.", defs, above
            )


def _describe(node: dict[str, Any], defs: dict[str, Any]) -> None:
    """Every field's description (its model's, else field_docs'), ending with its run-key
    membership. A model reused at two paths is one object: described where first met."""
    for path, field in _fields(node, "", defs):
        if "description" not in field:
            field["description"] = _doc(path)
        if not field["description"].endswith((KEYED, UNKEYED)):
            field["description"] += " " + (KEYED if in_run_key(path) else UNKEYED)


def _array_item(field: dict[str, Any]) -> dict[str, Any] | None:
    """The item schema of a list field (also of an optional list), else None."""
    if field.get("type") == "array" and isinstance(field.get("items"), dict):
        return field["items"]
    for alt in field.get("anyOf", []):
        if alt.get("type") == "array" and isinstance(alt.get("items"), dict):
            return alt["items"]
    return None


def schema_text() -> str:
    return json.dumps(spec_json_schema(), indent=2, ensure_ascii=False) + "\n"


FIELDS_BEGIN = "<!-- fields:begin (generated by `ablate schema --markdown`; do not edit) -->"
FIELDS_END = "<!-- fields:end -->"
_RANGES = (("minimum", "≥"), ("exclusiveMinimum", ">"), ("maximum", "≤"), ("exclusiveMaximum", "<"))


def field_rows() -> list[tuple[str, str, str, str]]:
    """(path, type and range, default, description) of every field, in the schema's order."""
    schema = spec_json_schema()
    defs = schema.get("$defs", {})
    rows: list[tuple[str, str, str, str]] = []
    for path, field in _fields(schema, "", defs):
        kind = _type_of(field, defs)
        shown = "default" in field and kind != "mapping"  # a model's default: its fields'
        default = json.dumps(field["default"]) if shown else ""
        rows.append((path, kind, default, field.get("description", "")))
    return rows


def _type_of(field: dict[str, Any], defs: dict[str, Any]) -> str:
    if "$ref" in field:
        return "mapping"
    if "enum" in field:
        return " \\| ".join(json.dumps(v) for v in field["enum"])
    if "const" in field:
        return json.dumps(field["const"])
    for key in ("anyOf", "oneOf"):
        if key in field:
            parts = [_type_of(alt, defs) for alt in field[key]]
            return " \\| ".join(dict.fromkeys(p for p in parts if p))
    kind = field.get("type", "any")
    if kind == "array":
        items = field.get("items")
        inner = _type_of(items, defs) if isinstance(items, dict) else "any"
        text = f"list of {inner}"
    elif kind == "object":
        text = "mapping"
    else:
        text = str(kind)
    bounds = [f"{sym} {field[k]}" for k, sym in _RANGES if k in field]
    if "maxItems" in field:
        bounds.append(f"at most {field['maxItems']} items")
    return text + (f" ({', '.join(bounds)})" if bounds else "")


def fields_markdown() -> str:
    """The field reference of docs/specs.md: one table row per field."""
    lines = [FIELDS_BEGIN, "", "| Field | Type | Default | What it is |", "|:--|:--|:--|:--|"]
    for path, kind, default, text in field_rows():
        cell = text.replace("|", "\\|").replace("\n", " ")
        lines.append(f"| `{path}` | {kind} | {f'`{default}`' if default else ''} | {cell} |")
    return "\n".join([*lines, "", FIELDS_END]) + "\n"
