"""The U-Net of ARUS (003_5c615332ef8e7054.txt, section II-F) and a small fast variant.

The paper gives: a U-Net (Ronneberger et al. 2015, its ref. [17]) "with a depth of 4 and with a number of 64
starting filters", 128 × 128 input. It is silent on the blocks, the loss and the optimiser. "Depth" and
"starting filters" are the two arguments ``num_layers`` and ``filters`` of ``custom_unet`` in karolzak's
``keras-unet`` package, the common Keras U-Net of the time, so we follow its defaults where the paper is
silent (written down here, as the project's rule asks):

* ``depth`` encoder levels; level ``i`` has ``base_filters · 2^i`` channels; a bottleneck of
  ``base_filters · 2^depth`` (64 → 1024 for the paper's net, as in Ronneberger's);
* each block: conv 3×3 (same padding, no bias) → ReLU → BatchNorm → spatial dropout (``dropout``, 0.3,
  encoder and bottleneck only: ``use_dropout_on_upsampling=False``) → conv 3×3 → ReLU → BatchNorm;
* 2×2 max pooling down; 2×2 stride-2 transposed convolution up (``upsample_mode="deconv"``), concatenated
  with the skip connection; a 1×1 convolution to ``n_classes`` logits (softmax at inference);
* He-normal initialisation of the convolutions.

The loss (cross-entropy + soft Dice, :func:`segmentation_loss`) and Adam are our choices, see
:mod:`rus_gym.segmentation.train`.

``UNet(n_classes, depth=4, base_filters=64)`` is the paper's configuration (:data:`PAPER_CONFIG`, about 31 M
parameters); :data:`FAST_CONFIG` (depth 4, 8 filters, 64 × 64 input) is the light net the paper's discussion proposes
("a lighter U-Net model ... with a reduced depth or fewer initial filters") and the one whose weights ship.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Final

import torch
import torch.nn.functional as F
from torch import nn

from rus_gym.errors import check_choice, check_range

__all__ = ["FAST_CONFIG", "PAPER_CONFIG", "VARIANTS", "UNet", "UNetConfig", "segmentation_loss"]


@dataclass(frozen=True)
class UNetConfig:
    """Architecture of a :class:`UNet` (everything needed to rebuild it from a weights file)."""

    depth: int = 4
    base_filters: int = 64
    dropout: float = 0.3
    batch_norm: bool = True
    input_size: int = 128
    in_channels: int = 1

    def __post_init__(self) -> None:
        for arg, lo, hi in (("depth", 1, 7), ("base_filters", 1, 256), ("input_size", 8, 1024),
                            ("in_channels", 1, 16)):
            v = getattr(self, arg)
            if int(v) != v:
                raise ValueError(f"{arg}={v!r} must be an integer in [{lo}, {hi}]")
            check_range(arg, v, lo, hi)
        check_range("dropout", self.dropout, 0.0, 0.95)
        if self.input_size % (2**self.depth):
            raise ValueError(f"input_size={self.input_size} must be divisible by 2**depth = {2**self.depth}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


PAPER_CONFIG: Final = UNetConfig(depth=4, base_filters=64, dropout=0.3, input_size=128)
"""ARUS II-F: depth 4, 64 starting filters, 128 × 128 input."""
FAST_CONFIG: Final = UNetConfig(depth=4, base_filters=8, dropout=0.1, input_size=64)
"""The shipped light variant: depth 4, 8 starting filters, on the 128 × 128 frame area-downsampled to 64 × 64
(logits upsampled back): ARUS IV proposes fewer filters for speed; halving the input is what brings one frame
to a few ms on one core (measured: 64 px ≈ 4 ms, 128 px ≈ 10 ms for this net)."""
VARIANTS: Final[dict[str, UNetConfig]] = {"fast": FAST_CONFIG, "paper": PAPER_CONFIG}


class _Block(nn.Sequential):
    """conv 3×3 → ReLU → BN → spatial dropout → conv 3×3 → ReLU → BN (keras-unet ``conv2d_block``)."""

    def __init__(self, cin: int, cout: int, dropout: float, batch_norm: bool):
        layers: list[nn.Module] = [nn.Conv2d(cin, cout, 3, padding=1, bias=not batch_norm), nn.ReLU(inplace=True)]
        if batch_norm:
            layers.append(nn.BatchNorm2d(cout))
        if dropout > 0:
            layers.append(nn.Dropout2d(dropout))
        layers += [nn.Conv2d(cout, cout, 3, padding=1, bias=not batch_norm), nn.ReLU(inplace=True)]
        if batch_norm:
            layers.append(nn.BatchNorm2d(cout))
        super().__init__(*layers)


class UNet(nn.Module):
    """U-Net returning per-class logits ``(B, n_classes, H, W)`` for a ``(B, in_channels, H, W)`` float input.

    Args:
        n_classes: output classes (index 0 = background).
        config: the architecture (:data:`PAPER_CONFIG`, :data:`FAST_CONFIG` or any :class:`UNetConfig`);
            keyword overrides (``depth=…``, ``base_filters=…``) replace its fields.
    """

    def __init__(self, n_classes: int, config: UNetConfig = PAPER_CONFIG, **overrides: Any):
        super().__init__()
        if int(n_classes) != n_classes or not 2 <= n_classes <= 64:
            raise ValueError(f"n_classes={n_classes!r} must be an integer in [2, 64]")
        if overrides:
            config = UNetConfig(**{**config.as_dict(), **overrides})
        self.config = config
        self.n_classes = int(n_classes)
        f, d, p, bn = config.base_filters, config.depth, config.dropout, config.batch_norm
        self.down = nn.ModuleList()
        cin = config.in_channels
        for i in range(d):
            self.down.append(_Block(cin, f * 2**i, p, bn))
            cin = f * 2**i
        self.bottleneck = _Block(cin, f * 2**d, p, bn)
        self.up = nn.ModuleList()
        self.up_blocks = nn.ModuleList()
        cin = f * 2**d
        for i in reversed(range(d)):
            self.up.append(nn.ConvTranspose2d(cin, f * 2**i, 2, stride=2))
            self.up_blocks.append(_Block(2 * f * 2**i, f * 2**i, 0.0, bn))
            cin = f * 2**i
        self.head = nn.Conv2d(cin, self.n_classes, 1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for block in self.down:
            x = block(x)
            skips.append(x)
            x = F.max_pool2d(x, 2)
        x = self.bottleneck(x)
        for up, block, skip in zip(self.up, self.up_blocks, reversed(skips)):
            x = block(torch.cat([up(x), skip], dim=1))
        return self.head(x)

    def n_parameters(self) -> int:
        return sum(int(p.numel()) for p in self.parameters())


def segmentation_loss(logits: torch.Tensor, target: torch.Tensor, dice_weight: float = 1.0,
                      class_weights: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy + ``dice_weight`` · (1 − mean soft Dice over the foreground classes present in the batch).

    ``logits`` ``(B, C, H, W)``, ``target`` ``(B, H, W)`` int64. The soft Dice of class ``c`` is
    ``2 Σ p_c t_c / (Σ p_c + Σ t_c)`` over the batch; classes absent from the batch (no true pixel) are left
    out so that an empty class does not reward predicting nothing.
    """
    ce = F.cross_entropy(logits, target, weight=class_weights)
    if dice_weight == 0:
        return ce
    prob = logits.softmax(dim=1)
    onehot = F.one_hot(target, logits.shape[1]).permute(0, 3, 1, 2).to(prob.dtype)
    inter = (prob * onehot).sum(dim=(0, 2, 3))[1:]
    tsum = onehot.sum(dim=(0, 2, 3))[1:]
    psum = prob.sum(dim=(0, 2, 3))[1:]
    present = tsum > 0
    if not bool(present.any()):
        return ce
    dice = (2 * inter[present] + 1.0) / (psum[present] + tsum[present] + 1.0)
    return ce + dice_weight * (1.0 - dice.mean())


def check_variant(variant: str) -> UNetConfig:
    """The :class:`UNetConfig` of ``variant`` (``"fast"`` or ``"paper"``)."""
    return VARIANTS[check_choice("variant", variant, VARIANTS)]
