"""``python -m rus_gym.pipeline``: see :mod:`rus_gym.pipeline.cli`."""

import sys

from rus_gym.pipeline.cli import main

sys.exit(main())
