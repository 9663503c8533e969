"""UltrasoundExtractor: output shapes per observation mode, gradient flow, use of every input, SB3 wiring."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO, SAC

from policies.extractors import FEATURE_EXTRACTORS, ImageCNN, UltrasoundExtractor

th.set_num_threads(1)


def dict_space(size: int = 64, n_features: int = 5) -> gym.spaces.Dict:
    return gym.spaces.Dict(
        {
            "image": gym.spaces.Box(0, 255, (1, size, size), np.uint8),
            "features": gym.spaces.Box(-np.inf, np.inf, (n_features,), np.float32),
        }
    )


class TinyDictEnv(gym.Env):
    """Reward = −|action − mean image brightness| on a 1×64×64 image + a features vector."""

    def __init__(self) -> None:
        self.observation_space = dict_space()
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._t = 0

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "image": self.np_random.integers(0, 256, (1, 64, 64), dtype=np.uint8),
            "features": self.np_random.normal(size=5).astype(np.float32),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        return self._obs(), -float(np.abs(action).sum()), False, self._t >= 16, {}


def _batch(space: gym.spaces.Dict, n: int, seed: int = 0) -> dict[str, th.Tensor]:
    rng = np.random.default_rng(seed)
    img_shape = space["image"].shape
    return {
        "image": th.as_tensor(rng.random((n, *img_shape)), dtype=th.float32),
        "features": th.as_tensor(rng.normal(size=(n, *space["features"].shape)), dtype=th.float32),
    }


@pytest.mark.parametrize("size", [64, 128])
def test_dict_output_shape(size: int) -> None:
    space = dict_space(size, n_features=7)
    ext = UltrasoundExtractor(space, image_dim=96, features_hidden=(32, 48))
    assert ext.features_dim == 96 + 48
    out = ext(_batch(space, 3))
    assert out.shape == (3, 96 + 48)
    assert th.isfinite(out).all()


def test_image_only_and_features_only_paths() -> None:
    image = gym.spaces.Box(0, 255, (1, 128, 128), np.uint8)
    ext = UltrasoundExtractor(image, image_dim=64)
    assert ext.features_dim == 64 and ext.vector_keys == []
    assert ext(th.rand(2, 1, 128, 128)).shape == (2, 64)
    flat = gym.spaces.Box(-1, 1, (9,), np.float32)
    ext = UltrasoundExtractor(flat, features_hidden=(16,))
    assert ext.features_dim == 16 and ext.image_keys == []
    assert ext(th.zeros(4, 9)).shape == (4, 16)
    passthrough = UltrasoundExtractor(flat, features_hidden=())
    x = th.randn(2, 9)
    assert th.equal(passthrough(x), x)


def test_gradient_reaches_every_parameter() -> None:
    space = dict_space(64)
    ext = UltrasoundExtractor(space)
    ext(_batch(space, 8)).pow(2).sum().backward()
    for name, p in ext.named_parameters():
        assert p.grad is not None, name
        assert th.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_output_depends_on_image_and_features() -> None:
    space = dict_space(64)
    ext = UltrasoundExtractor(space)
    a = _batch(space, 2, seed=1)
    b = {"image": th.flip(a["image"], dims=[-1]), "features": a["features"]}
    c = {"image": a["image"], "features": a["features"] + 1.0}
    with th.no_grad():
        ya, yb, yc = ext(a), ext(b), ext(c)
    n_img = ext.cnns["image"].out_dim
    assert not th.allclose(ya[:, :n_img], yb[:, :n_img])
    assert th.allclose(ya[:, n_img:], yb[:, n_img:])
    assert th.allclose(ya[:, :n_img], yc[:, :n_img])
    assert not th.allclose(ya[:, n_img:], yc[:, n_img:])


def test_bad_spaces_and_arguments() -> None:
    with pytest.raises(TypeError, match="observation_space"):
        UltrasoundExtractor(gym.spaces.Discrete(3))
    with pytest.raises(TypeError, match="'mode'"):
        UltrasoundExtractor(gym.spaces.Dict({"mode": gym.spaces.Discrete(2)}))
    with pytest.raises(ValueError, match="in_shape"):
        ImageCNN((1, 8, 8))
    with pytest.raises(ValueError, match="channels"):
        ImageCNN((1, 64, 64), channels=(8, 8))


@pytest.mark.parametrize("algo", [PPO, SAC])
def test_sb3_multi_input_policy_uses_the_extractor(algo: type) -> None:
    env = TinyDictEnv()
    kwargs = (
        {"n_steps": 16, "batch_size": 16, "n_epochs": 1}
        if algo is PPO
        else {"learning_starts": 8, "batch_size": 8, "buffer_size": 64}
    )
    model = algo(
        "MultiInputPolicy",
        env,
        seed=0,
        device="cpu",
        policy_kwargs={
            "features_extractor_class": FEATURE_EXTRACTORS["UltrasoundExtractor"],
            "features_extractor_kwargs": {"image_dim": 32, "features_hidden": [16]},
        },
        **kwargs,
    )
    assert isinstance(
        model.policy.features_extractor if algo is PPO else model.actor.features_extractor,
        UltrasoundExtractor,
    )
    model.learn(32)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
