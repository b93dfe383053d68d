"""The numerics tripwire: sources that define numbers cannot change without a decision."""

from __future__ import annotations

import pytest

from ablate import code_identity as ci

pytestmark = pytest.mark.fast


def test_numerics_sources_match_the_recorded_digest() -> None:
    digest = ci.numerics_digest()
    assert digest == ci.NUMERICS_DIGEST, (
        f"the numerics sources of core_policy changed (digest {digest}, recorded "
        f"{ci.NUMERICS_DIGEST} in ablate/code_identity.py). If any trained or evaluated number "
        f"can change, bump CODE_VERSION; otherwise set NUMERICS_DIGEST = {digest!r} and say "
        f"why in the commit message."
    )


def test_digest_covers_every_backbone_and_the_benchmarks() -> None:
    names = {p.relative_to(ci.NUMERICS_PACKAGE).as_posix() for p in ci.numerics_sources()}
    for required in ("act.py", "unet.py", "policy.py", "data.py", "train.py", "evaluate.py",
                     "envs/metaworld.py", "envs/camera.py", "ema.py", "conv1d.py"):  # fmt: skip
        assert required in names


def test_code_changes_trip_the_digest_but_docstrings_and_comments_do_not() -> None:
    base = 'def f(x):\n    """Why."""\n    return x * 2  # double\n'
    reworded = 'def f(x):\n    """Why, said better."""\n    # a note\n    return x * 2\n'
    changed = 'def f(x):\n    """Why."""\n    return x * 3\n'
    assert ci._code_only(base) == ci._code_only(reworded)
    assert ci._code_only(base) != ci._code_only(changed)


def test_run_environment_names_the_code_and_libraries() -> None:
    env = ci.run_environment()
    assert env["code_version"] == ci.CODE_VERSION
    assert env["numerics_digest"] == ci.numerics_digest()
    assert len(env["git_commit"]) == 40 or env["git_commit"] == "unknown"
    assert env["git_dirty"] in ("true", "false", "unknown")
    assert env["torch"].startswith("2.") and env["numpy"] != "absent"
    assert env["mujoco"] != "absent" and env["metaworld"] != "absent"
