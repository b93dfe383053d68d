from __future__ import annotations

import pytest
from pydantic import ValidationError

from core_policy.config import PolicyConfig, TrainConfig, TrendConfig

pytestmark = pytest.mark.fast


@pytest.mark.parametrize(
    ("data", "field", "message"),
    [
        ({"horizon": {"horizon": 6}}, "horizon", "divisible by 2**(levels-1) = 4"),
        ({"horizon": {"n_obs": 9, "horizon": 8}}, "n_obs", "must not exceed horizon"),
        ({"horizon": {"n_action": 7}}, "n_action", "runs past horizon"),
        ({"trend": {"offsets": []}}, "offsets", "must not be empty"),
        ({"trend": {"offsets": [5, -1]}}, "offsets", "positive frame counts"),
        ({"trend": {"offsets": [5, 5]}}, "offsets", "distinct"),
        ({"trend": {"gate_bias": 1.0}}, "gate_bias", "must be negative"),
        ({"trend": {"predictor": "transformer"}}, "predictor", "'mlp' or 'diffusion'"),
        ({"trend": {"injection": "everywhere"}}, "injection", "bottleneck"),
        ({"unet": {"down_dims": [60, 128]}}, "down_dims", "divisible by n_groups=8"),
        ({"unet": {"kernel_size": 4}}, "kernel_size", "must be odd"),
        ({"diffusion": {"inference_steps": 200}}, "inference_steps", "must not exceed"),
        ({"n_points": 0}, "n_points", "greater than or equal to 1"),
        ({"trend": {"lamda_future": 1.0}}, "lamda_future", "Extra inputs are not permitted"),
    ],
)
def test_invalid_policy_configs_name_the_field(data: dict, field: str, message: str) -> None:
    with pytest.raises(ValidationError) as err:
        PolicyConfig.model_validate(data)
    text = str(err.value)
    assert field in text
    assert message in text


def test_defaults_follow_the_paper() -> None:
    cfg = PolicyConfig()
    assert (cfg.horizon.n_obs, cfg.horizon.horizon, cfg.horizon.n_action) == (3, 8, 6)
    assert cfg.trend.offsets == (5, 10, 15, 20)
    assert cfg.trend.latent_dim == 256 and cfg.trend.lambda_future == 1.0
    assert cfg.n_targets == 32  # K x 2 x 4
    assert cfg.diffusion.prediction_type == "sample" and cfg.diffusion.inference_steps == 10
    train = TrainConfig()
    assert (train.lr, train.betas, train.weight_decay) == (1e-4, (0.95, 0.999), 1e-6)


def test_offsets_are_sorted() -> None:
    assert TrendConfig(offsets=(20, 5)).offsets == (5, 20)
