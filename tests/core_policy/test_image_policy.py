"""The 2-D image baseline (``dp``): Diffusion Policy's image encoder in the PointNet's place,
over frames MetaWorld renders beside its point clouds (benchmark option image_size)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from core_policy.config import EvalConfig, TrainConfig
from core_policy.image_encoder import ImageEncoder
from core_policy.policy import MTGPolicy
from core_policy.variants import ARCHITECTURE_VARIANTS, deep_merge

from .conftest import tiny_config

TASK = "reach-v3"
SIZE = 32  # pixels per side: small enough for a test, large enough for the ResNet's strides


@pytest.mark.fast
def test_the_image_trunk_is_resnet18() -> None:
    """At DP's width (64) the trunk has ResNet-18's 11,176,512 convolution and norm parameters
    (torchvision's resnet18 without its fc layer; GroupNorm has BatchNorm's affine count), plus
    the spatial softmax's keypoint convolution and the projection."""
    enc = ImageEncoder(width=64, keypoints=32, out_dim=64)
    trunk = sum(p.numel() for m in (enc.stem, enc.stages) for p in m.parameters())
    assert trunk == 11_176_512
    assert sum(p.numel() for p in enc.parameters()) == trunk + (512 * 32 + 32) + (64 * 64 + 64)
    out = enc(torch.randint(0, 256, (5, 84, 84, 3), dtype=torch.uint8))
    assert out.shape == (5, 64) and torch.isfinite(out).all()


@pytest.mark.fast
def test_spatial_softmax_finds_a_bright_spot() -> None:
    """The pool's output is the expected position of each keypoint map: a map peaked at one
    pixel gives that pixel's coordinates in [-1, 1]."""
    from core_policy.image_encoder import SpatialSoftmax

    pool = SpatialSoftmax(channels=1, keypoints=1)
    with torch.no_grad():
        pool.keypoints.weight.fill_(1.0)
        pool.keypoints.bias.zero_()
    features = torch.zeros(1, 1, 5, 9)
    features[0, 0, 4, 0] = 100.0  # bottom-left pixel
    assert torch.allclose(pool(features), torch.tensor([[-1.0, 1.0]]), atol=1e-4)


@pytest.mark.fast
def test_dp_is_a_configuration_of_the_one_policy() -> None:
    """dp swaps the frame encoder only: the UNet, its schedule and the state MLP are dp3's."""
    dp3 = MTGPolicy(tiny_config({"trend": {"enabled": False}}))
    dp = MTGPolicy(tiny_config(ARCHITECTURE_VARIANTS["dp"]))
    assert dp.obs_encoder.points is None and dp.obs_encoder.image is not None
    assert dp3.obs_encoder.image is None and dp3.obs_encoder.points is not None
    shapes = lambda p: {k: v.shape for k, v in p.state_dict().items() if k.startswith("unet.")}  # noqa: E731
    assert shapes(dp) == shapes(dp3)
    dumped = dp3.cfg.model_dump(mode="json")
    assert "observation" not in dumped["encoder"]  # late field at its default: keys unchanged
    assert dp.cfg.model_dump(mode="json")["encoder"]["observation"] == "image"


@pytest.fixture(scope="module")
def image_bench():  # type: ignore[no-untyped-def]
    from core_policy.envs.metaworld import MetaWorldBenchmark

    return MetaWorldBenchmark(n_points=64, point_cloud={"width": 48, "height": 48}, image_size=SIZE)


@pytest.fixture(scope="module")
def image_demos(image_bench, tmp_path_factory) -> Path:  # type: ignore[no-untyped-def]
    ref = image_bench.make_dataset([TASK], 2, 0, tmp_path_factory.mktemp("img"), progress=False)
    return Path(ref.path)


@pytest.mark.sim
def test_demos_and_evaluation_see_the_same_images(image_bench, image_demos) -> None:
    """Rendering is deterministic: replaying a demo's seed and actions in an evaluation env
    gives, frame by frame, the very images the demo cache holds."""
    from core_policy.data import ReplayBuffer

    buf = ReplayBuffer.load(image_demos)
    assert buf.image is not None and buf.image.dtype == np.uint8
    assert buf.image.shape == (len(buf.action), SIZE, SIZE, 3)
    seed = buf.attrs["episode_seeds"][0]
    env = image_bench.make_env(TASK)
    try:
        frame = env.reset(seed)
        for t in range(6):
            assert np.array_equal(frame.image, buf.image[t]), t
            frame, _ = env.step(buf.action[t])
    finally:
        env.close()
    assert buf.image[:6].std() > 0  # a picture, not a blank frame


@pytest.mark.sim
def test_images_change_the_dataset_digest_only_where_asked(image_bench) -> None:
    from core_policy.envs.metaworld import MetaWorldBenchmark

    plain = MetaWorldBenchmark(n_points=64, point_cloud={"width": 48, "height": 48})
    assert "image_size" not in plain.dataset_spec([TASK], 2, 0)
    assert plain.dataset_digest(TASK, 2, 0) != image_bench.dataset_digest(TASK, 2, 0)


@pytest.mark.sim
def test_a_tiny_dp_trains_and_evaluates(image_bench, image_demos) -> None:
    from core_policy.evaluate import evaluate
    from core_policy.train import train

    cfg = tiny_config(
        deep_merge(
            ARCHITECTURE_VARIANTS["dp"], {"encoder": {"image_width": 4, "image_keypoints": 4}}
        )
    )
    losses: list[float] = []
    result = train(
        cfg,
        TrainConfig(epochs=2, batch_size=16, lr=1e-3, warmup_steps=1, seed=0),
        image_demos,
        log=lambda m, s: losses.append(m["loss"]),
    )
    assert len(losses) == 2 and all(np.isfinite(losses))
    records = evaluate(
        image_bench.make_evaluator(TASK), result.policy, EvalConfig(episodes=2, max_steps=12)
    )
    assert len(records) == 2 and all(r.steps > 0 for r in records)


@pytest.mark.sim
def test_one_renderer_serves_every_env_of_a_task(image_bench) -> None:
    """The envs of a task share one renderer per process (a GL context each was 190 MB),
    closed with the last of them: a frame is the same whichever env's model the shared
    renderer was built from, since the scene is posed from the data it is handed
    (box-close-v3: the box, a visible body, is placed by the seed)."""
    from core_policy.envs import metaworld

    task = "box-close-v3"
    fresh = lambda: metaworld.MetaWorldEnv(task, image_bench.point_cloud, SIZE)  # noqa: E731
    b = fresh()
    own = b.reset(11).image.copy()  # the renderer is built from b's model
    b.close()
    assert not [k for k in metaworld._IMAGE_VIEWS if k[0] == task]  # closed with its last env
    a, b = fresh(), fresh()
    try:
        a.reset(3)  # now it is built from a's model, with the box elsewhere
        shared = b.reset(11).image
        assert np.array_equal(own, shared)
        assert not np.array_equal(a.reset(3).image, shared)
        ((_, users),) = [v for k, v in metaworld._IMAGE_VIEWS.items() if k[0] == task]
        assert users == 2
    finally:
        a.close(), b.close()
    assert not [k for k in metaworld._IMAGE_VIEWS if k[0] == task]


def test_only_an_image_policy_gathers_images(image_demos) -> None:
    """A point-cloud policy's batches carry no frames even from a dataset that has them (they
    would be copied for nothing); an image policy on a dataset without them is told why."""
    from core_policy.data import ReplayBuffer
    from core_policy.train import build_sampler

    dp = tiny_config(ARCHITECTURE_VARIANTS["dp"])
    dp3 = tiny_config({"trend": {"enabled": False}})
    buf = ReplayBuffer.load(image_demos)
    assert "image" in build_sampler(dp, TrainConfig(), buf).batch(np.arange(2))["obs"]
    assert "image" not in build_sampler(dp3, TrainConfig(), buf).batch(np.arange(2))["obs"]
    plain = ReplayBuffer.load(image_demos, images=False)
    assert plain.image is None
    with pytest.raises(ValueError, match="the dataset has no data/image"):
        build_sampler(dp, TrainConfig(), plain).batch(np.arange(2))


@pytest.mark.fast
@pytest.mark.parametrize("width", [4, 7, 16, 23])
def test_any_image_width_builds(width: int) -> None:
    """GroupNorm needs groups that divide the channels: DP's channels / 16 where 16 divides
    them, else the largest divisor below that (width 7 once raised inside the plan)."""
    enc = ImageEncoder(width=width, keypoints=4, out_dim=8)
    assert enc(torch.zeros(2, 32, 32, 3, dtype=torch.uint8)).shape == (2, 8)
