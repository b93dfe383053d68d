"""Reading spec YAML within bounds: safe loading, ``extends`` chains, ``--set`` overrides.

Input is bounded before anything is built from it (see ``MAX_SPEC_BYTES`` and below): the
parser's event stream is checked for size, depth and absurd integers first, so an alias bomb,
3000-deep nesting, a 5000-digit integer or a binary file ends in one line and exit code 2 in
milliseconds instead of minutes of tree walks or a traceback. ``extends`` stays inside the
spec's own folder tree and the shipped ``specs/`` unless the caller allows more. Every problem
is a :class:`ablate.spec.errors.SpecError` naming the file, key path and value.
"""

from __future__ import annotations

import codecs
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ablate.spec.errors import (
    KEY_PATH_PATTERN,
    KEY_SEGMENT,
    MISSING,
    KeyPath,
    Provenance,
    SpecError,
    SpecIssue,
    display_path,
    format_path,
    step_into,
)

# Bounds on what a spec may expand to: a file, every file it extends, each --set value. Far
# above any real spec (the shipped ones are 1-5 KB and at most 400 values with their bases),
# low enough that the pure-Python parser refuses the worst input within a second; checked on
# the parser's events before any node is built.
MAX_SPEC_BYTES = 256 * 1024  # one file
MAX_NODES = 20_000  # values (mappings, lists, scalars) in all, an alias counting its anchor's
MAX_DEPTH = 64  # nesting, through aliases and below a --set key path too
MAX_INT_CHARS = 100  # an integer's text (Python refuses to parse past 4300 digits)
MAX_SPEC_FILES = 32  # files read for one spec: extends chains and diamonds included
# The shipped specs (the repository's specs/), which any spec may extend.
SHIPPED_SPECS = Path(__file__).resolve().parents[2] / "specs"
_EXTENDS_ANYWHERE: ContextVar[bool] = ContextVar("ablate_extends_anywhere", default=False)


@contextmanager
def extends_anywhere(allowed: bool = True) -> Iterator[None]:
    """Within the block, ``extends`` may name files outside the spec's folder tree (the CLI's
    ``--allow-extends-outside``, for commands whose spec loading happens deep in a report)."""
    token = _EXTENDS_ANYWHERE.set(allowed)
    try:
        yield
    finally:
        _EXTENDS_ANYWHERE.reset(token)


class _UniqueKeyLoader(yaml.SafeLoader):
    """Safe loading that rejects duplicate keys (YAML silently keeps the last one)."""


def _construct_mapping(
    loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False
) -> dict:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


@dataclass
class _Budget:
    """What one spec has used of its bounds so far (all its files and --set values)."""

    nodes: int = 0
    files: int = 0


class _BoundsError(Exception):
    """Input past a bound: what, the line it was found at (0: unknown), and the bound."""

    def __init__(self, message: str, line: int = 0, bound: str = "") -> None:
        super().__init__(message)
        self.line, self.bound = line, bound


_INT_TAG = "tag:yaml.org,2002:int"


def _check_bounds(text: str, budget: _Budget) -> None:
    """Walk the parser's events (no tree is built, nothing recurses) and raise _BoundsError past
    MAX_NODES expanded values, MAX_DEPTH levels or an integer longer than MAX_INT_CHARS.

    An alias counts its anchor's whole subtree again, as every reader of the loaded tree walks
    it (a shared object to PyYAML, a tree to key paths, merges and validation); an alias to a
    node that contains it (a cycle) is refused.
    """
    loader = _UniqueKeyLoader(text)
    try:
        open_: list[list[Any]] = []  # per open collection: [count before it, tallest child, anchor]
        closed: dict[str, tuple[int, int]] = {}  # anchor -> (expanded values, height)
        while loader.check_event():
            event = loader.get_event()
            line = event.start_mark.line + 1 if event.start_mark else 0
            if isinstance(event, yaml.CollectionStartEvent):
                open_.append([budget.nodes, 0, event.anchor])
                budget.nodes += 1
                if len(open_) > MAX_DEPTH:
                    raise _BoundsError(f"YAML nested deeper than {MAX_DEPTH} levels", line)
            elif isinstance(event, yaml.CollectionEndEvent):
                before, tallest, anchor = open_.pop()
                size, height = budget.nodes - before, tallest + 1
                if anchor is not None:
                    closed[anchor] = (size, height)
                if open_:
                    open_[-1][1] = max(open_[-1][1], height)
            elif isinstance(event, yaml.ScalarEvent):
                tag = event.tag
                if tag in (None, "!"):
                    tag = loader.resolve(yaml.ScalarNode, event.value, event.implicit)
                if tag == _INT_TAG and len(event.value) > MAX_INT_CHARS:
                    raise _BoundsError(
                        f"YAML integer of {len(event.value)} characters",
                        line,
                        f"at most {MAX_INT_CHARS}",
                    )
                budget.nodes += 1
                if event.anchor is not None:
                    closed[event.anchor] = (1, 1)
                if open_:
                    open_[-1][1] = max(open_[-1][1], 1)
            elif isinstance(event, yaml.AliasEvent):
                if any(entry[2] == event.anchor for entry in open_):
                    raise _BoundsError(f"YAML alias *{event.anchor} inside its own anchor", line)
                size, height = closed.get(event.anchor, (1, 1))  # undefined: the composer says
                budget.nodes += size
                if len(open_) + height > MAX_DEPTH:
                    raise _BoundsError(
                        f"YAML nested deeper than {MAX_DEPTH} levels",
                        line,
                        f"alias *{event.anchor}",
                    )
                if open_:
                    open_[-1][1] = max(open_[-1][1], height)
            if budget.nodes > MAX_NODES:
                raise _BoundsError(
                    f"YAML expands to more than {MAX_NODES} values",
                    line,
                    "an alias counts its anchor's values again",
                )
    finally:
        loader.dispose()


def load_yaml_text(
    text: str, source: str | None, key: str = "<root>", budget: _Budget | None = None
) -> Any:
    """Parse YAML within the bounds above (safe loading, duplicate keys refused); any problem is
    one SpecIssue at ``source``/``key`` naming the line."""
    budget = budget or _Budget()

    def issue(message: str, line: int = 0, bound: str = "") -> SpecError:
        where = f" at line {line}" if line else ""
        note = f" ({bound})" if bound else ""
        return SpecError([SpecIssue(source, key, f"{message}{where}{note}")])

    if len(text) > MAX_SPEC_BYTES:
        raise issue(f"longer than {MAX_SPEC_BYTES} characters (a spec is a few KB)")
    try:
        _check_bounds(text, budget)
        return yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader subclass
    except _BoundsError as e:
        raise issue(str(e), e.line, e.bound) from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(e, "problem", None) or str(e)
        raise SpecError([SpecIssue(source, key, f"invalid YAML{where}: {problem}")]) from None
    except (ValueError, OverflowError, RecursionError) as e:  # e.g. a date 2024-13-45
        raise issue(f"invalid YAML value: {e}") from None


def read_yaml(path: Path, budget: _Budget | None = None) -> dict[str, Any]:
    """A spec file's mapping, read within the bounds above (at most MAX_SPEC_BYTES, UTF-8)."""
    shown = display_path(path)
    if path.is_dir():
        raise SpecError("is a directory, not a spec file", path)
    if path.exists() and not path.is_file():
        raise SpecError("not a regular file (a device or a pipe), not a spec file", path)
    try:
        with path.open("rb") as f:
            data = f.read(MAX_SPEC_BYTES + 1)
    except OSError as e:
        raise SpecError(f"cannot read spec: {e.strerror}", path) from None
    if len(data) > MAX_SPEC_BYTES:
        raise SpecError(f"larger than {MAX_SPEC_BYTES} bytes (a spec is a few KB)", path)
    if data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        raise SpecError("UTF-16 or UTF-32 text (byte-order mark); save the spec as UTF-8", path)
    if b"\x00" in data:
        offset = data.index(b"\x00")
        line = data[:offset].count(b"\n") + 1
        raise SpecError(
            f"a NUL byte at line {line} (offset {offset}): a binary file or UTF-16 text, not "
            f"a UTF-8 spec",
            path,
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = e.object[: e.start].count(b"\n") + 1
        raise SpecError(
            f"not UTF-8 text: byte {e.object[e.start]:#04x} at line {line} "
            f"(offset {e.start}); save the spec as UTF-8",
            path,
        ) from None
    budget = budget or _Budget()
    budget.files += 1
    if budget.files > MAX_SPEC_FILES:
        raise SpecError(f"extends reads more than {MAX_SPEC_FILES} files in all", path)
    tree = load_yaml_text(text, shown, budget=budget)
    if tree is None:
        raise SpecError(
            [SpecIssue(shown, "<root>", "the file is empty (a spec is a YAML mapping of keys)")]
        )
    if not isinstance(tree, dict):
        raise SpecError([SpecIssue(shown, "<root>", "a spec must be a mapping", tree)])
    return tree


def load_yaml_chain(
    path: Path,
    _stack: tuple[Path, ...] = (),
    *,
    allow_outside: bool | None = None,
    _roots: tuple[Path, ...] | None = None,
    _budget: _Budget | None = None,
) -> tuple[dict[str, Any], Provenance]:
    """Load ``path`` and everything it ``extends`` into one dict, remembering key origins.

    ``extends`` may name files in the folder tree of the spec first loaded and in the shipped
    ``specs/``, so that a spec from elsewhere (a download, a shared folder) cannot make the
    command read, and quote in its errors, any file the user can read; ``allow_outside``
    (default: inside :func:`extends_anywhere`) lifts that.
    """
    path = path.resolve()
    shown = display_path(path)
    budget = _budget or _Budget()
    if allow_outside is None:
        allow_outside = _EXTENDS_ANYWHERE.get()
    roots = _roots if _roots is not None else (path.parent, SHIPPED_SPECS.resolve())
    if path in _stack:
        chain = " -> ".join(display_path(p) for p in (*_stack, path))
        raise SpecError(f"circular extends: {chain}", path)
    data = read_yaml(path, budget)
    parents = data.pop("extends", None)
    if isinstance(parents, str):
        parents = [parents]
    if parents is not None and not (
        isinstance(parents, list) and all(isinstance(p, str) for p in parents)
    ):
        raise SpecError(
            [SpecIssue(shown, "extends", "expected a path or a list of paths", parents)]
        )
    merged: dict[str, Any] = {}
    prov = Provenance(default=shown)
    for parent in parents or []:
        target = (path.parent / parent).resolve()
        if not allow_outside and not any(target.is_relative_to(r) for r in roots):
            msg = (
                f"outside {display_path(roots[0])} (the spec's folder) and {display_path(roots[1])} "
                f"(the shipped specs); pass --allow-extends-outside to read it"
            )
            raise SpecError([SpecIssue(shown, "extends", msg, parent)])
        if not target.is_file():
            raise SpecError([SpecIssue(shown, "extends", "no such file", parent)])
        sub, sub_prov = load_yaml_chain(
            target, (*_stack, path), allow_outside=allow_outside, _roots=roots, _budget=budget
        )
        merged = _merge_recording(merged, sub, prov, sub_prov.file_of)
    merged = _merge_recording(merged, data, prov, shown)
    return merged, prov


def _merge_recording(
    base: dict[str, Any], top: dict[str, Any], prov: Provenance, source: Any, prefix: KeyPath = ()
) -> dict[str, Any]:
    """Deep merge (lists replaced) that keeps ``prov`` pointing at the winning file per key."""
    out = dict(base)
    for k, v in top.items():
        p = (*prefix, k)
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge_recording(out[k], v, prov, source, p)
        else:
            out[k] = v
            prov.record(v, source, p)
    return out


def parse_key_path(text: str) -> KeyPath:
    """A --set key: 'variants[1].diff.train.lr' or 'tasks.0' -> ('variants', 1, 'diff', ...);
    ValueError for anything else (an unclosed bracket, an empty name)."""
    if not KEY_PATH_PATTERN.fullmatch(text):
        raise ValueError(text)
    return tuple(
        int(i) if i else (int(n) if n.isdigit() else n) for n, i in KEY_SEGMENT.findall(text)
    )


def apply_overrides(
    raw: dict[str, Any], overrides: Sequence[str], prov: Provenance
) -> dict[str, Any]:
    """Apply ``key.path=value`` strings (values parsed as YAML, within the file bounds) after
    all merging. ``variants[1].diff.train.lr`` (or ``variants.1....``) addresses the second
    variant; a key that is no key path, or runs past a list or a value, is refused."""
    for text in overrides:
        key, sep, value_text = text.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SpecError([SpecIssue("--set", text, "expected KEY.PATH=VALUE")])
        try:
            path = parse_key_path(key)
        except ValueError:
            raise SpecError(
                [
                    SpecIssue(
                        "--set",
                        key,
                        "not a key path: names separated by dots, list items as [N] "
                        "(e.g. variants[1].diff.train.lr)",
                    )
                ]
            ) from None
        if len(path) > MAX_DEPTH:
            raise SpecError([SpecIssue("--set", key, f"deeper than {MAX_DEPTH} keys")])
        value = _override_value(value_text, key) if value_text.strip() else ""
        if len(path) + _height(value) > MAX_DEPTH:
            raise SpecError([SpecIssue("--set", key, f"nested deeper than {MAX_DEPTH} levels")])
        node: Any = raw
        for i, part in enumerate(path[:-1]):
            child = step_into(node, part)
            if child is MISSING and isinstance(node, dict):
                child = node[part] = [] if isinstance(path[i + 1], int) else {}
                prov.origins[path[: i + 1]] = "--set"  # a key only --set wrote: blame --set
            if child is MISSING:
                raise SpecError([SpecIssue("--set", format_path(path[: i + 1]), "no such key")])
            node = child
        last = path[-1]
        if not (isinstance(node, dict) or step_into(node, last) is not MISSING):
            raise SpecError([SpecIssue("--set", format_path(path), "no such key")])
        node[last] = value
        prov.record(value, "--set", path)
    return raw


def _override_value(text: str, key: str) -> Any:
    """A --set value parsed as YAML within the bounds; its problems name ``--set: key``."""
    try:
        return load_yaml_text(text, "--set", key)
    except SpecError as e:
        (issue,) = e.issues
        message = issue.message.replace("invalid YAML", "value is not valid YAML", 1)
        raise SpecError([SpecIssue("--set", key, message, text)]) from None


def _height(value: Any) -> int:
    """Levels of nesting of a parsed value (bounded: it passed _check_bounds)."""
    if isinstance(value, dict):
        return 1 + max((_height(v) for v in value.values()), default=0)
    if isinstance(value, list):
        return 1 + max((_height(v) for v in value), default=0)
    return 0
