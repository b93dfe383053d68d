"""Where a spec's keys came from, and the errors that name them: file, key path, value.

Kept apart from the models because its job is different: remember which file every key came
from, so that an error deep in a merged, re-validated variant still points at the line a
researcher has to edit. The reading itself (bounded YAML, ``extends`` chains, ``--set``) is
:mod:`ablate.spec.reading`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError

KeyPath = tuple[str | int, ...]
MISSING: Any = object()
KEY_SEGMENT = re.compile(r"([^.\[\]]+)|\[(\d+)\]")
# A --set key: names separated by dots, list indices as [N] or a number between dots.
_NAME = r"[^.\[\]\s]+"
KEY_PATH_PATTERN = re.compile(rf"{_NAME}(?:\[\d+\])*(?:\.{_NAME}(?:\[\d+\])*)*")

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}")


def check_name(name: str, what: str = "study") -> str:
    """The one rule for study and variant names: they become folder names (reports/<study>/,
    MLflow experiments), so letters, digits and ``_ . -``, starting with a letter or digit
    (``..``, ``a/b`` and hidden names are refused); at most 128 characters."""
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise ValueError(
            f"invalid {what} name: use letters, digits and _ . - (starting with a letter or "
            f"digit, at most 128 characters)"
        )
    return name


def parse_path(text: str | KeyPath) -> KeyPath:
    """'variants[1].diff.policy' -> ('variants', 1, 'diff', 'policy')."""
    if isinstance(text, tuple):
        return text
    return tuple(int(i) if i else n for n, i in KEY_SEGMENT.findall(text))


def format_path(path: KeyPath) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "<root>"


def display_path(path: Path) -> str:
    """Relative to the working directory when below it, else absolute."""
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    return str(path) if rel.startswith("..") else rel


@dataclass(frozen=True)
class SpecIssue:
    """One problem: where (file, key path), what was there, what was expected."""

    file: str | None
    path: str
    message: str
    value: Any = MISSING

    def __str__(self) -> str:
        where = f"{self.file}: {self.path}" if self.file else self.path
        got = "" if self.value is MISSING else f" (got {_short(self.value)})"
        return f"{where}: {self.message}{got}"


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class SpecError(Exception):
    """A user mistake in a spec; the CLI prints it (exit code 2) instead of a traceback."""

    def __init__(self, issues: Sequence[SpecIssue] | str, file: str | Path | None = None) -> None:
        if isinstance(issues, str):
            issues = [
                SpecIssue(None if file is None else display_path(Path(file)), "<root>", issues)
            ]
        # The same problem (e.g. in the base) is seen once per variant; report it once.
        self.issues = list({str(i): i for i in issues}.values())
        super().__init__(str(self))

    def __str__(self) -> str:
        if len(self.issues) == 1:  # one problem, one line
            return f"invalid study spec: {self.issues[0]}"
        head = f"invalid study spec ({len(self.issues)} problems)"
        return head + ":\n" + "\n".join(f"  - {i}" for i in self.issues)

    @classmethod
    def from_validation(
        cls,
        error: ValidationError,
        prov: Provenance,
        model: type[BaseModel],
        *,
        root: str | None = None,
        variant: tuple[int, str] | None = None,
        diff: dict[str, Any] | None = None,
    ) -> SpecError:
        """Translate pydantic errors into issues whose paths are relative to the spec file.

        For a variant, an error on a key the variant's diff sets points at the diff; anything
        else (e.g. a cross-field check) points at the base config it came from.
        """
        issues = []
        for err in error.errors():
            loc: KeyPath = tuple(err["loc"])
            if root is not None and variant is not None and has_key(diff or {}, loc):
                path: KeyPath = ("variants", variant[0], "diff", root, *loc)
            else:
                path = ((root,) if root else ()) + loc
            msg = str(err["msg"]).removeprefix("Value error, ")
            value = err.get("input", MISSING)
            if err["type"] == "value_error" and _fields_at(model, loc):
                # A model-level check names no field: blame the key it mentions that was set
                # last (the child spec or --set that broke a base which was valid on its own).
                below: KeyPath | None = None
                if variant is not None and diff and root is not None:
                    key = _culprit([(*loc, *p) for p in _paths(_dig(diff, loc), ())[1:]], msg, loc)
                    if key is not None:
                        path, below = ("variants", variant[0], "diff", root, *key), key[len(loc) :]
                else:
                    key = prov.culprit(path, msg)
                    if key is not None:
                        path, below = key, key[len(path) :]
                if below is not None:
                    for part in below:
                        value = step_into(value, part)
            if err["type"] == "extra_forbidden":
                allowed = _fields_at(model, loc[:-1])
                msg = "unknown key" + (
                    f"; expected one of: {', '.join(allowed)}" if allowed else ""
                )
            if variant is not None:
                msg = f"in variant {variant[1]!r}: {msg}"
            if err["type"] == "missing" or (
                isinstance(value, dict) and err["type"] != "extra_forbidden"
            ):
                value = MISSING
            issues.append(prov.issue(path, msg, value))
        return cls(issues)


def step_into(node: Any, part: str | int) -> Any:
    """node[part] for a mapping key or an in-range list index, else MISSING."""
    if isinstance(node, dict):
        return node.get(part, MISSING)
    if isinstance(node, list) and isinstance(part, int) and part < len(node):
        return node[part]
    return MISSING


def _dig(d: Any, loc: KeyPath) -> Any:
    for part in loc:
        d = step_into(d, part)
    return d if isinstance(d, dict) else {}


def _culprit(candidates: Sequence[KeyPath], message: str, prefix: KeyPath) -> KeyPath | None:
    """The last candidate key whose name (or dotted path below ``prefix``) the message uses."""
    hits = []
    for p in candidates:
        rel = ".".join(str(x) for x in p[len(prefix) :])
        name = str(p[-1])
        if rel in message or re.search(rf"(?<![\w.]){re.escape(name)}\b", message):
            hits.append(p)
    return hits[-1] if hits else None


def _paths(tree: Any, prefix: KeyPath) -> list[KeyPath]:
    out = [prefix]
    if isinstance(tree, dict):
        for k, v in tree.items():
            out += _paths(v, (*prefix, k))
    return out


def has_key(d: Any, loc: KeyPath) -> bool:
    """Whether the nested mapping/list ``d`` holds a value at key path ``loc``."""
    for part in loc:
        d = step_into(d, part)
        if d is MISSING:
            return False
    return True


def _fields_at(model: type[BaseModel], loc: KeyPath) -> list[str]:
    """The keys a model accepts at ``loc`` (for 'expected one of ...' hints)."""
    tp: Any = model
    for part in loc:
        tp = _unwrap(tp)
        if isinstance(part, int) or not (isinstance(tp, type) and issubclass(tp, BaseModel)):
            continue
        if part not in tp.model_fields:
            return []
        tp = tp.model_fields[part].annotation
    tp = _unwrap(tp)
    return list(tp.model_fields) if isinstance(tp, type) and issubclass(tp, BaseModel) else []


def _unwrap(tp: Any) -> Any:
    """Optional[X] / tuple[X, ...] / list[X] -> X (one level; enough for our models)."""
    origin = get_origin(tp)
    if origin in (tuple, list, Union) or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in get_args(tp) if a is not type(None) and a is not Ellipsis]
        models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
        return models[0] if models else (args[0] if args else tp)
    return tp


@dataclass
class Provenance:
    """Which file (or ``--set``) supplied each key path of the merged spec."""

    origins: dict[KeyPath, str] = field(default_factory=dict)
    default: str | None = None

    @classmethod
    def unknown(cls) -> Provenance:
        return cls()

    def record(self, tree: Any, source: Any, prefix: KeyPath = ()) -> None:
        """Attribute ``tree`` (which replaced whatever was at ``prefix``) to ``source``.

        ``source`` is a name, or a callable giving the name of each sub-path (used when a
        whole already-merged parent chain is folded in).
        """
        for p in [p for p in self.origins if p[: len(prefix)] == prefix]:
            del self.origins[p]
        for p in _paths(tree, prefix):
            self.origins[p] = source(p) if callable(source) else source

    def file_of(self, path: KeyPath) -> str | None:
        for n in range(len(path), -1, -1):
            if path[:n] in self.origins:
                return self.origins[path[:n]]
        return self.default

    def culprit(self, prefix: KeyPath, message: str) -> KeyPath | None:
        """For a check over the whole subtree at ``prefix``: the key below it that the message
        names and that was set last (origins are kept in the order they were recorded)."""
        below = [p for p in self.origins if len(p) > len(prefix) and p[: len(prefix)] == prefix]
        return _culprit(below, message, prefix)

    def issue(self, path: str | KeyPath, message: str, value: Any = MISSING) -> SpecIssue:
        p = parse_path(path)
        return SpecIssue(self.file_of(p), format_path(p), message, value)


def flatten_keys(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> {"policy.unet.down_dims": [64, 128], ...}: dotted key paths to leaves."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_keys(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
