"""rus_gym.segmentation — the ARUS U-Net (003_5c615332ef8e7054.txt, II-F; Tables II–III) on simulated frames.

>>> from rus_gym.segmentation import load_segmenter, SEGMENTATION_TASKS
>>> seg = load_segmenter(task="forearm")          # doctest: +SKIP  (variant="fast": the shipped weights)
>>> labels, prob = seg.predict(frame.bmode)      # doctest: +SKIP  uint8 (H, W) or (B, H, W)
>>> truth = seg.label_map(frame.labels)          # doctest: +SKIP  tissue labels -> class indices

Modules: :mod:`.unet` (the network, paper and fast configurations, loss), :mod:`.data` (tasks, simulated
frames, cached datasets), :mod:`.segmenter` (inference, weights files), :mod:`.train` (training loop),
:mod:`.metrics` (Dice, IoU), :mod:`.bench`. CLI: ``python -m rus_gym.segmentation train|evaluate``.
"""

from rus_gym.segmentation.data import SEGMENTATION_TASKS, SegmentationTask, load_dataset
from rus_gym.segmentation.segmenter import Segmenter, load_segmenter
from rus_gym.segmentation.unet import FAST_CONFIG, PAPER_CONFIG, UNet, UNetConfig

__all__ = [
    "FAST_CONFIG",
    "PAPER_CONFIG",
    "SEGMENTATION_TASKS",
    "SegmentationTask",
    "Segmenter",
    "UNet",
    "UNetConfig",
    "load_dataset",
    "load_segmenter",
]
