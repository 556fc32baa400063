"""Paired per-seed ratios of feature-cell MSE for the moving average of the weights
(`[model] ema_decay = 0.995`, this folder's studies, both strategies) against the loop's
default before it (`../speed-floor/fine` for active, `../speed-floor/random` for the random
walk; the same scenes, seeds, budgets and test, README.md says at which commits).

    python results/ema/compare.py   # from the project's root

The tables are `../both_strategies.py`'s, with §12's default as the base.
"""

import sys
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))  # the shared script beside this folder

from both_strategies import learning, table  # noqa: E402

BASE = {"active": HERE.parent / "speed-floor" / "fine", "random": HERE.parent / "speed-floor" / "random"}

if __name__ == "__main__":
    table(HERE, "ema", BASE)
    learning(HERE)
