"""The `sweeps:` section of a spec: one config value over a list, as named variants on an axis.

Example::

    sweeps:
      - {axis: lambda, path: policy.trend.lambda_future, values: [0.1, 0.3, 1.0]}
      - axis: opt
        product:
          - {path: train.lr, values: [3.0e-4, 1.0e-3]}
          - {path: train.batch_size, values: [32, 64]}

gives the variants ``lambda-0.1``, ``lambda-0.3``, ``lambda-1.0`` on axis ``lambda`` and
``opt-0.0003-32``, ``opt-0.0003-64``, ``opt-0.001-32``, ``opt-0.001-64`` on axis ``opt``, after
the hand-written ``variants:``. Each is the study's base configuration (``policy:``, ``train:``,
``data:``) with the one (or two) key paths set, exactly as if its ``diff:`` had been written by
hand: the run key hashes the resolved config, so a value equal to the base's gives the base's
run key and trains once, and a spec's other variants keep their keys.

Expansion happens on the merged YAML, before the study is validated (``--set sweeps[0].values=
[0.5]`` works): the validated StudySpec, and the spec.yaml a run records, hold only the expanded
variants. A path the config does not have, a value its field refuses, or a name outside the name
rules is a SpecError at ``sweeps[i]...`` naming the file, the key path and the value.
"""

from __future__ import annotations

import copy
import difflib
import itertools
from typing import Any

from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from ablate.spec.errors import Provenance, SpecError, SpecIssue, check_name, parse_path
from ablate.spec.models import _AUTO_TRAIN, MAX_VARIANTS, DataSpec
from ablate.spec.search import point_to_diff
from core_policy.config import PolicyConfig, TrainConfig
from core_policy.config import StrictModel as _Strict
from core_policy.variants import deep_merge

KEY = "sweeps"
ROOTS: dict[str, type[BaseModel]] = {"policy": PolicyConfig, "train": TrainConfig, "data": DataSpec}
# Set by ablate.spec.loading from the benchmark and the training mode: a sweep would be refused
# later with a less direct message.
_AUTO_POLICY = ("state_dim", "action_dim", "n_points", "task_embedding.n_tasks")
_AUTO = {f"train.{k}": why for k, why in _AUTO_TRAIN.items()} | {
    f"policy.{k}": "set automatically from the benchmark and training mode" for k in _AUTO_POLICY
}


class SweepDim(_Strict):
    """One key path and the values it takes."""

    path: str
    values: tuple[Any, ...] = Field(min_length=1, max_length=MAX_VARIANTS)


class Sweep(_Strict):
    """One axis: a key path over its values, or the product of two such dimensions."""

    axis: str
    path: str | None = None
    values: tuple[Any, ...] | None = Field(None, min_length=1, max_length=MAX_VARIANTS)
    product: tuple[SweepDim, ...] | None = Field(None, min_length=2, max_length=2)
    description: str = ""

    _axis = field_validator("axis")(lambda v: check_name(v, "axis"))

    @model_validator(mode="after")
    def _one_form(self) -> Sweep:
        single = self.path is not None or self.values is not None
        if single == (self.product is not None):
            raise ValueError("give either `path:` and `values:`, or `product:` of two of them")
        if single and (self.path is None or self.values is None):
            raise ValueError("`path:` and `values:` go together")
        if self.product and self.product[0].path == self.product[1].path:
            raise ValueError(f"product: the same path twice ({self.product[0].path})")
        return self

    def dims(self) -> tuple[SweepDim, ...]:
        if self.product is not None:
            return self.product
        return (SweepDim(path=str(self.path), values=tuple(self.values or ())),)


class _Sweeps(_Strict):
    sweeps: tuple[Sweep, ...] = Field(max_length=MAX_VARIANTS)


def value_label(value: Any) -> str | None:
    """A value as it appears in a variant name (None: no scalar or list of scalars).

    Floats keep Python's shortest repr (0.1, 1.0, 1e-05; '+' dropped: 1e20), booleans and None
    are lower case, lists join their items with 'x' ([32, 64] -> 32x64)."""
    if isinstance(value, bool) or value is None:
        return str(value).lower()
    if isinstance(value, float):
        return repr(value).replace("+", "")
    if isinstance(value, int | str):
        return str(value)
    flat = isinstance(value, list | tuple) and not any(
        isinstance(v, list | tuple | dict) for v in value
    )
    return "x".join(str(value_label(v)) for v in value) if flat and value else None


def _path_problem(path: str) -> str | None:
    """Why ``path`` is no config value a variant may set (None: it is one)."""
    root, _, rest = path.partition(".")
    if root not in ROOTS or not rest:
        return "must start with policy., train. or data. (like a variant diff)"
    if path in _AUTO:
        return f"cannot be swept: {_AUTO[path]}"
    model: type[BaseModel] | None = ROOTS[root]
    done = root
    for part in rest.split("."):
        if model is None:
            return f"{done} is a value, not a section: nothing below it"
        if part not in model.model_fields:
            near = difflib.get_close_matches(part, list(model.model_fields), n=3)
            hint = f"; did you mean {', '.join(near)}?" if near else ""
            return f"{done} has no key {part!r} (keys: {', '.join(model.model_fields)}){hint}"
        model = _model_of(model.model_fields[part].annotation)
        done = f"{done}.{part}"
    if model is not None:
        return f"{path} is a section ({', '.join(model.model_fields)}): sweep one of its keys"
    return None


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The config model a field holds (directly or as ``X | None``), else None (a value)."""
    candidates = [annotation, *getattr(annotation, "__args__", ())]
    for c in candidates:
        if isinstance(c, type) and issubclass(c, BaseModel):
            return c
    return None


def _refusal(raw: dict[str, Any], path: str, value: Any) -> str | None:
    """What the field at ``path`` says about ``value`` over the study's base (None: accepted;
    a base that does not validate on its own is reported by the study's validation)."""
    root = path.partition(".")[0]
    found = raw.get(root)
    base: dict[str, Any] = found if isinstance(found, dict) else {}
    model = ROOTS[root]
    try:
        model.model_validate(base)
    except ValidationError:
        return None
    try:
        model.model_validate(deep_merge(base, point_to_diff({path: value})[root]))
    except ValidationError as e:
        first = e.errors()[0]
        where = ".".join(str(p) for p in (root, *first["loc"]))
        msg = str(first["msg"]).removeprefix("Value error, ")
        return msg if where == path else f"{where}: {msg}"
    return None


def expand_sweeps(raw: dict[str, Any], prov: Provenance) -> tuple[dict[str, Any], list[SpecIssue]]:
    """``raw`` without ``sweeps:`` and with their variants appended to ``variants:``, and the
    problems found (each at ``sweeps[i]...``); values with a problem add no variant."""
    if KEY not in raw:
        return raw, []
    out = {k: v for k, v in raw.items() if k != KEY}
    try:
        sweeps = _Sweeps.model_validate({KEY: raw[KEY]}).sweeps
    except ValidationError as e:
        return out, SpecError.from_validation(e, prov, _Sweeps).issues
    listed = out.get("variants")
    existing: list[Any] = listed if isinstance(listed, list) else []
    taken = {v.get("name"): f"variants[{i}]" for i, v in enumerate(existing) if isinstance(v, dict)}
    issues: list[SpecIssue] = []
    added: list[tuple[int, dict[str, Any]]] = []
    for i, sweep in enumerate(sweeps):
        found, variants = _expand_one(out, i, sweep, prov, taken)
        issues += found
        added += [(i, v) for v in variants]
    if len(existing) + len(added) > MAX_VARIANTS:
        n = len(existing) + len(added)
        return out, [prov.issue(KEY, f"would make {n} variants, more than {MAX_VARIANTS}")]
    if added:
        out["variants"] = [*copy.deepcopy(existing), *(v for _, v in added)]
        for k, (i, _) in enumerate(added, start=len(existing)):  # errors name the sweep's file
            if (source := prov.file_of(parse_path(f"{KEY}[{i}]"))) is not None:
                prov.origins[("variants", k)] = source
    return out, issues


def _expand_one(
    raw: dict[str, Any], i: int, sweep: Sweep, prov: Provenance, taken: dict[Any, str]
) -> tuple[list[SpecIssue], list[dict[str, Any]]]:
    issues: list[SpecIssue] = []
    dims = sweep.dims()
    good: list[list[tuple[Any, str]]] = []  # per dimension: (value, label) accepted
    for d, dim in enumerate(dims):
        where = f"{KEY}[{i}]" + (f".product[{d}]" if sweep.product else "")
        if (problem := _path_problem(dim.path)) is not None:
            issues.append(prov.issue(f"{where}.path", problem, dim.path))
            good.append([])
            continue
        accepted, labels = [], set()
        for j, value in enumerate(dim.values):
            at = f"{where}.values[{j}]"
            label = value_label(value)
            if label is None:
                msg = "a sweep value must be a scalar or a list of scalars (it names a variant)"
                issues.append(prov.issue(at, msg, value))
            elif label in labels:
                issues.append(prov.issue(at, f"{dim.path}: the same value twice", value))
            elif (refused := _refusal(raw, dim.path, value)) is not None:
                issues.append(prov.issue(at, f"{dim.path} refuses it: {refused}", value))
            else:
                accepted.append((value, label))
            labels.add(label)
        good.append(accepted)
    variants = []
    for combo in itertools.product(*good):
        name = "-".join([sweep.axis, *(label for _, label in combo)])
        point = {dim.path: value for dim, (value, _) in zip(dims, combo, strict=True)}
        try:
            check_name(name, "variant")
        except ValueError as e:
            issues.append(prov.issue(f"{KEY}[{i}]", f"{e}: {name!r}", list(point.values())))
            continue
        if name in taken:
            msg = f"makes variant {name!r}, already the name of {taken[name]}"
            issues.append(prov.issue(f"{KEY}[{i}].axis", msg, sweep.axis))
            continue
        taken[name] = f"{KEY}[{i}]"
        described = ", ".join(f"{p}={v!r}" for p, v in point.items())
        variants.append(
            {
                "name": name,
                "axis": sweep.axis,
                "diff": point_to_diff(point),
                "description": sweep.description or f"sweep: {described}",
            }
        )
    return issues, variants


__all__ = ["KEY", "Sweep", "SweepDim", "expand_sweeps", "value_label"]
