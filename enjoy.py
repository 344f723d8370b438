"""Run a trained agent with the RL Zoo: ``python enjoy.py --algo mvrl --env ... -f logs/ --exp-id 1``"""

import sb3_mvrl  # noqa: F401  (registers the partially observed task ids)
from sb3_mvrl.zoo import enjoy

if __name__ == "__main__":
    enjoy()
