"""Feature extractors for the suite's observations, chosen for speed on a CPU.

:class:`UltrasoundExtractor` handles the three observation modes of the RUS environments:

- ``obs_mode="dict"``: ``{"image": Box(0, 255, (1, H, W), uint8), "features": Box(float32), ...}`` —
  every image-like key goes through its own small strided CNN, all other keys are flattened,
  concatenated and go through one MLP; the outputs are concatenated;
- ``obs_mode="image"``: a single image ``Box`` — the CNN alone (the "plain path");
- a flat ``Box`` of features — the MLP alone (so one class serves every mode).

The CNN is four strided convolutions (8×8/4, 4×4/2, 3×3/2, 3×3/2, with padding so that 64² and 128²
inputs both work) followed by a linear layer to ``image_dim`` features. For a 1×128×128 B-mode frame
that is about 5 M multiply-adds, against ≈ 15 M for SB3's NatureCNN on the same frame; forward +
backward it runs 2–2.5× faster on one CPU thread (bench ``training.UltrasoundExtractor.samples_per_s``).
SB3's policies divide ``uint8`` images by 255 before they reach the extractor (``normalize_images``).

:data:`FEATURE_EXTRACTORS` is the registry of extractor class names that hyperparameter YAML files
may refer to (``policy_kwargs: {features_extractor_class: UltrasoundExtractor}``); the training
configuration resolves names through it rather than evaluating strings.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from torch import nn

__all__ = ["FEATURE_EXTRACTORS", "ImageCNN", "UltrasoundExtractor"]

# (kernel, stride, padding) of the four strided convolutions.
_CONV_GEOMETRY: Final[tuple[tuple[int, int, int], ...]] = ((8, 4, 2), (4, 2, 1), (3, 2, 1), (3, 2, 1))


def _is_image(space: gym.Space) -> bool:
    # check_channels=False: our images are channel-first with one channel; SB3's check wants 1, 3 or 4.
    return isinstance(space, gym.spaces.Box) and is_image_space(space, check_channels=False)


class ImageCNN(nn.Module):
    """Four strided convolutions with ReLU, flattened, then ``Linear → ReLU`` to ``out_dim`` features.

    Args:
        in_shape: channel-first image shape ``(C, H, W)``; ``H`` and ``W`` at least 16.
        channels: output channels of the four convolutions.
        out_dim: size of the output vector.
    """

    def __init__(
        self, in_shape: Sequence[int], channels: Sequence[int] = (16, 32, 64, 64), out_dim: int = 128
    ):
        super().__init__()
        if len(in_shape) != 3 or min(in_shape[1:]) < 16:
            raise ValueError(
                f"in_shape={tuple(in_shape)!r} is not a channel-first image; allowed: (C, H, W), H, W >= 16"
            )
        if len(channels) != len(_CONV_GEOMETRY) or min(channels) < 1:
            raise ValueError(
                f"channels={tuple(channels)!r}; allowed: {len(_CONV_GEOMETRY)} positive integers"
            )
        if out_dim < 1:
            raise ValueError(f"out_dim={out_dim!r}; allowed: a positive integer")
        layers: list[nn.Module] = []
        c_in = int(in_shape[0])
        for c_out, (k, s, p) in zip(channels, _CONV_GEOMETRY):
            layers += [nn.Conv2d(c_in, int(c_out), kernel_size=k, stride=s, padding=p), nn.ReLU()]
            c_in = int(c_out)
        layers.append(nn.Flatten())
        self.conv = nn.Sequential(*layers)
        with th.no_grad():
            n_flat = int(self.conv(th.zeros(1, *(int(d) for d in in_shape))).shape[1])
        self.head = nn.Sequential(nn.Linear(n_flat, out_dim), nn.ReLU())
        self.out_dim = out_dim

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``(N, C, H, W)`` float images → ``(N, out_dim)`` features."""
        return self.head(self.conv(x))


def _mlp(n_in: int, hidden: Sequence[int]) -> tuple[nn.Module, int]:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(n_in, int(h)), nn.ReLU()]
        n_in = int(h)
    return nn.Sequential(*layers), n_in


class UltrasoundExtractor(BaseFeaturesExtractor):
    """CNN for B-mode images + MLP for force and features, concatenated (see the module docstring).

    Args:
        observation_space: a ``Dict`` of ``Box`` spaces (image keys and vector keys), a single image
            ``Box`` or a flat vector ``Box``.
        cnn_channels: output channels of the CNN's four convolutions.
        image_dim: features per image key.
        features_hidden: hidden sizes of the MLP over the concatenated non-image keys; its last size is
            the MLP's output size. Empty: the raw (flattened) features are passed through.

    The output size ``features_dim`` is ``n_images * image_dim + (features_hidden[-1] or n_raw)``.
    """

    def __init__(
        self,
        observation_space: gym.Space,
        cnn_channels: Sequence[int] = (16, 32, 64, 64),
        image_dim: int = 128,
        features_hidden: Sequence[int] = (64, 64),
    ):
        if isinstance(observation_space, gym.spaces.Dict):
            subspaces = dict(observation_space.spaces)
        elif isinstance(observation_space, gym.spaces.Box):
            subspaces = {"": observation_space}
        else:
            raise TypeError(
                f"observation_space={observation_space!r} is not supported; allowed: Dict of Box, or Box"
            )
        for key, space in subspaces.items():
            if not isinstance(space, gym.spaces.Box):
                raise TypeError(f"observation_space[{key!r}]={space!r} is not supported; allowed: Box")
        image_keys = [k for k, s in subspaces.items() if _is_image(s)]
        vector_keys = [k for k in subspaces if k not in image_keys]
        n_raw = sum(int(np.prod(subspaces[k].shape or (1,))) for k in vector_keys)
        cnns = {k or "image": ImageCNN(subspaces[k].shape or (), cnn_channels, image_dim) for k in image_keys}
        mlp, n_mlp = _mlp(n_raw, features_hidden if vector_keys else ())
        super().__init__(
            observation_space, features_dim=len(image_keys) * image_dim + (n_mlp if vector_keys else 0)
        )
        self.image_keys = image_keys
        self.vector_keys = vector_keys
        self.cnns = nn.ModuleDict(cnns)
        self.mlp = mlp

    def forward(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        """Preprocessed observations (images already scaled to [0, 1]) → ``(N, features_dim)``."""
        obs = observations if isinstance(observations, dict) else {"": observations}
        parts = [self.cnns[k or "image"](obs[k]) for k in self.image_keys]
        if self.vector_keys:
            flat = th.cat([th.flatten(obs[k], start_dim=1) for k in self.vector_keys], dim=1)
            parts.append(self.mlp(flat))
        return th.cat(parts, dim=1)


#: Extractor classes a hyperparameter file may name in ``policy_kwargs.features_extractor_class``.
FEATURE_EXTRACTORS: Final[dict[str, type[BaseFeaturesExtractor]]] = {
    "UltrasoundExtractor": UltrasoundExtractor,
    "NatureCNN": NatureCNN,
    "CombinedExtractor": CombinedExtractor,
    "FlattenExtractor": FlattenExtractor,
}
