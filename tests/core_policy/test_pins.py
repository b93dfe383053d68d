"""The live policy matches pins recorded from the pre-refactor code (tests/core_policy/pins.py).

What a checkpoint or a finished run depends on and a shape test cannot see: the order of
``parameters()`` (optimizer state is indexed by it), the state_dict keys, the RNG draws at init
(each parameter's first values) and in compute_loss / predict_action (a loss and an action block).
bench/refactor_identity.py checks every variant bit for bit; this is its cheap CPU guard.
"""

from __future__ import annotations

import json

import pytest

from .pins import FIXTURE, PINNED, record

pytestmark = pytest.mark.fast

# The pins were written by one machine's CPU kernels; another ISA may round differently in the
# last bits, while any reordering moves these numbers by far more than the tolerances.
VALUE_REL, LOSS_REL, ACTION_ABS = 1e-6, 1e-5, 1e-5


@pytest.fixture(scope="module")
def live() -> dict:
    return record()


@pytest.mark.parametrize("name", list(PINNED))
def test_parameter_order_init_and_rng_order_are_the_pre_refactor_ones(name: str, live: dict):
    expected = json.loads(FIXTURE.read_text())["pins"][name]
    got = live[name]
    assert [p[:2] for p in got["parameters"]] == [p[:2] for p in expected["parameters"]]
    for (key, _, values), (_, _, want) in zip(
        got["parameters"], expected["parameters"], strict=True
    ):
        assert values == pytest.approx(want, rel=VALUE_REL, abs=1e-8), key
    assert got["state_dict"] == expected["state_dict"]
    assert list(got["metrics"]) == list(expected["metrics"])
    assert got["metrics"] == pytest.approx(expected["metrics"], rel=LOSS_REL)
    assert got["actions"] == pytest.approx(expected["actions"], abs=ACTION_ABS)
