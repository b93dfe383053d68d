"""Number and text formatting shared by the Markdown, CSV and LaTeX writers.

Rounding is half-up on the decimal value, as papers print it (48.25 -> 48.3); Python's round()
is half-even on the binary float and would print 48.2. Float noise from averaging (e.g.
48.24999999999999) is removed first by quantizing to 1e-9.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from decimal import ROUND_HALF_EVEN, ROUND_HALF_UP, Decimal
from pathlib import Path
from typing import Any

_NOISE = Decimal("1e-9")


def to_decimal(value: float) -> Decimal:
    """The decimal a float 'means', with accumulated binary noise below 1e-9 removed."""
    return Decimal(repr(float(value))).quantize(_NOISE, rounding=ROUND_HALF_EVEN)


def round_half_up(value: float, digits: int) -> Decimal:
    return to_decimal(value).quantize(Decimal(1).scaleb(-digits), rounding=ROUND_HALF_UP)


def fmt_number(value: float | None, digits: int) -> str:
    """Half-up rounded fixed-point string; '' for missing. Negative zero prints as 0."""
    if value is None or not math.isfinite(value):
        return ""
    d = round_half_up(value, digits)
    return f"{abs(d) if d == 0 else d:f}"


def fmt_signed(value: float | None, digits: int) -> str:
    text = fmt_number(value, digits)
    return text if not text or text.startswith("-") else f"+{text}"


def fmt_params(count: int | None) -> str:
    """Parameter count as the paper prints it (262.43M); below a million in K (35.2K), so a
    small CPU-scale model's overhead does not round to 0.00M."""
    if count is None:
        return ""
    if abs(count) >= 1_000_000:
        return f"{fmt_number(count / 1e6, 2)}M"
    return f"{fmt_number(count / 1e3, 1)}K" if abs(count) >= 1000 else str(count)


def machine_number(value: float | None) -> str:
    """CSV value: full precision without float noise ('' for missing)."""
    if value is None or not math.isfinite(value):
        return ""
    text = f"{to_decimal(value).normalize():f}"
    return "0" if text in ("-0", "0") else text


_TEX = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    # Unicode that pdflatex cannot typeset in text mode without extra packages.
    "±": r"$\pm$",
    "×": r"$\times$",
    "Δ": r"$\Delta$",
    "†": r"\textsuperscript{\dag}",
    "‡": r"\textsuperscript{\ddag}",
    "—": "---",
    "–": "--",
}


def tex_table_end(notes: list[str]) -> list[str]:
    """Closing lines of a booktabs table*: rule, tabular end, footnote-size notes, table end."""
    out = ["\\bottomrule", "\\end{tabular}"]
    if notes:
        out.append("\\par\\smallskip\\raggedright\\footnotesize")
        out.append(" \\\\\n".join(tex_escape(n) for n in notes))
    out.append("\\end{table*}")
    return out


def tex_escape(text: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in str(text))


def md_escape(text: str) -> str:
    """Escape what breaks a Markdown table cell or turns 'DP3*' into emphasis."""
    return str(text).replace("\\", "\\\\").replace("|", "\\|").replace("*", "\\*")


def span(values: Sequence[int], empty: str) -> str:
    """'20', or '10–20' for a range of counts (one en dash format everywhere); ``empty`` if none."""
    distinct = sorted(set(values))
    if not distinct:
        return empty
    return str(distinct[0]) if len(distinct) == 1 else f"{distinct[0]}–{distinct[-1]}"


def write_formats(
    out_dir: Path,
    stem: str,
    writers: Mapping[str, Callable[[Any], str]],
    table: Any,
    formats: Sequence[str],
) -> list[Path]:
    """``<stem>.<fmt>`` for each asked format that ``writers`` can write; the paths written."""
    paths = []
    for fmt in (f for f in formats if f in writers):
        path = out_dir / f"{stem}.{fmt}"
        path.write_text(writers[fmt](table), encoding="utf-8")
        paths.append(path)
    return paths
