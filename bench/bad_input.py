"""Time and memory of refusing hostile or broken specs (issue 23, item 5: each under 2 s, in
bounded memory, with one line and exit code 2).

    python bench/bad_input.py [--cli]

Per input: the seconds `load_spec` takes to refuse it in this process (imports done) and the
peak Python allocation meanwhile (tracemalloc), and the first line of the message. With --cli
also the wall time of `python -m ablate.cli plan` in a subprocess (imports included), as a user
sees it, and its exit code. The tests (tests/ablate/cli/test_bounded_input.py) check the
behaviour, not the clock; this prints the clock. Numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEC = """name: bad
benchmark: {name: metaworld}
tasks: [reach-v3]
seeds: [0]
variants: [{name: dp3}, {name: ours}]
"""


def _bomb(levels: int = 9, width: int = 9) -> str:
    lines = ["l0: &l0 [" + ", ".join(["lol"] * width) + "]"]
    lines += [
        f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]" for i in range(1, levels + 1)
    ]
    return "\n".join(lines) + "\n" + SPEC


INPUTS: dict[str, tuple[str | bytes, list[str]]] = {
    "alias bomb 9x9": (_bomb(), []),
    "3000-deep [[[...]]]": ("policy: " + "[" * 3000 + "]" * 3000 + "\n" + SPEC, []),
    "3000-deep - - - x": ("policy:\n" + "- " * 3000 + "x\n" + SPEC, []),
    "5000-digit integer": (SPEC + "train: {epochs: " + "9" * 5000 + "}\n", []),
    "binary 64 KiB": (random.Random(0).randbytes(1 << 16), []),
    "UTF-16 (BOM)": (SPEC.encode("utf-16"), []),
    "UTF-16-LE (no BOM)": (SPEC.encode("utf-16-le"), []),
    "300 KiB comment": ("# " + "x" * 300_000 + "\n" + SPEC, []),
    "20k small keys": ("\n".join(f"k{i}: {i}" for i in range(20_000)) + "\n" + SPEC, []),
    "--set alias bomb": (
        SPEC,
        ["policy=" + _bomb().split("name:")[0].replace("\n", ", ").join("{}")],
    ),
    "--set 3000-deep": (SPEC, ["policy=" + "[" * 3000 + "]" * 3000]),
    "--set 5000 digits": (SPEC, ["train.epochs=" + "9" * 5000]),
}


def _refuse(path: Path, overrides: list[str]) -> str:
    from ablate.spec.errors import SpecError
    from ablate.spec.loading import load_spec

    try:
        load_spec(path, overrides)
    except SpecError as e:
        return str(e).splitlines()[0]
    return "(accepted)"


def _in_process(path: Path, overrides: list[str]) -> tuple[float, int, str]:
    """(seconds, peak bytes allocated, message): timed alone, then again under tracemalloc
    (which slows Python down several times)."""
    t0 = time.perf_counter()
    message = _refuse(path, overrides)
    seconds = time.perf_counter() - t0
    tracemalloc.start()
    _refuse(path, overrides)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return seconds, peak, message


def _cli(path: Path, overrides: list[str], workdir: Path) -> tuple[float, int]:
    sets = [a for o in overrides for a in ("--set", o)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "ablate.cli", "plan", str(path), "--workdir", str(workdir), *sets],
        capture_output=True, text=True, check=False, env=env, cwd=ROOT,
    )  # fmt: skip
    return time.perf_counter() - t0, proc.returncode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cli", action="store_true", help="also time the CLI in a subprocess")
    args = parser.parse_args()
    from ablate.spec.loading import load_spec  # noqa: F401  (imports outside the timings)

    with tempfile.TemporaryDirectory() as tmp:
        head = f"{'input':22s} {'load_spec s':>11s} {'peak MiB':>8s}"
        head += f" {'cli s':>6s} {'rc':>3s}" if args.cli else ""
        print(head + "  message")
        for name, (content, overrides) in INPUTS.items():
            path = Path(tmp) / "bad.yaml"
            if isinstance(content, bytes):
                path.write_bytes(content)
            else:
                path.write_text(content)
            seconds, peak, message = _in_process(path, overrides)
            row = f"{name:22s} {seconds:11.3f} {peak / 2**20:8.1f}"
            if args.cli:
                wall, rc = _cli(path, overrides, Path(tmp) / "wd")
                row += f" {wall:6.2f} {rc:3d}"
            print(f"{row}  {message[:110]}")


if __name__ == "__main__":
    main()
