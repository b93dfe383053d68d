"""One switch for the policy's fast CPU kernels, and the rule for where they may run.

The fast kernels are the GEMM convolutions of core_policy.conv1d (SameConv1d, Downsample1d,
Upsample1d) and the critical-point PointNet backward of core_policy.critical_points. They were
measured faster than torch's own kernels on the CPU only, and the backward calls private
``torch.ops.aten`` functions, so:

- they run only on CPU tensors (``x.device.type == "cpu"``); on CUDA or any other device every
  module takes torch's plain path;
- ``PolicyConfig.fast_kernels = False`` (a config field) or ``CORE_POLICY_FAST_KERNELS=0`` (an
  environment variable, read when a module is built) selects the plain path everywhere;
- a torch without the private functions falls back to the plain path with one warning
  (core_policy.critical_points.private_ops).

The two paths compute the same function with different float rounding (tests/core_policy/
test_kernels.py compares a training step and a sampling call both ways), so they are different
numbers: ``fast_kernels: false`` is dumped into the config and gives a run its own key, while
the default is left out of the dump (config._Versioned), so every run keyed before the field
existed keeps its key. The environment variable is not part of any key: it is an escape hatch
for a broken torch, and it warns once that its runs' rounding is not what their keys say.
"""

from __future__ import annotations

import functools
import os
import warnings

import torch
from torch import nn

ENV_VAR = "CORE_POLICY_FAST_KERNELS"
_OFF = ("0", "false", "no", "off")
_ON = ("", "1", "true", "yes", "on")


def env_allows_fast_kernels() -> bool:
    """False when ``CORE_POLICY_FAST_KERNELS`` is 0 / false / no / off (unset: True)."""
    value = os.environ.get(ENV_VAR, "1").strip().lower()
    if value in _OFF:
        _warn_env_off()
        return False
    if value not in _ON:
        raise ValueError(f"{ENV_VAR}={value!r}: use 1 (fast kernels, the default) or 0 (plain)")
    return True


@functools.cache
def _warn_env_off() -> None:
    warnings.warn(
        f"{ENV_VAR}=0: the policy runs torch's plain kernels everywhere; training and sampling "
        "round differently from the fast path, and run keys do not record the variable "
        "(set policy.fast_kernels: false in the spec to key such runs apart)",
        RuntimeWarning,
        stacklevel=3,
    )


class FastKernelModule(nn.Module):
    """A module with a fast CPU path: ``fast_kernels`` (set at build from the environment, and
    by ``set_fast_kernels``) and ``use_fast(x)``, the one test every fast path makes."""

    fast_kernels = True  # the class default: also what an instance unpickled from old code gets

    def init_fast_kernels(self) -> None:
        """Call from __init__: the environment's choice, until set_fast_kernels says otherwise."""
        self.fast_kernels = env_allows_fast_kernels()

    def use_fast(self, x: torch.Tensor) -> bool:
        """The fast path is allowed here: switched on, and ``x`` is a CPU tensor."""
        return self.fast_kernels and x.device.type == "cpu"


def set_fast_kernels(root: nn.Module, enabled: bool) -> None:
    """Switch every fast-kernel module under ``root``; the environment variable still wins."""
    allowed = enabled and env_allows_fast_kernels()
    for module in root.modules():
        if isinstance(module, FastKernelModule):
            module.fast_kernels = allowed
