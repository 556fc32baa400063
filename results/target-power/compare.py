"""A tempered entropy target with the loop's planning (`[loop] target_power = 2`, this folder's
studies, active only) against the loop's default (`../speed-floor/fine`, power 1) and the random
walk (`../speed-floor/random`): `../one_change.py` on this folder.

    python results/target-power/compare.py   # from the project's root
"""

import sys
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from one_change import table  # noqa: E402

if __name__ == "__main__":
    table(HERE, "power 2")
