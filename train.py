"""Train with the RL Zoo, MVRL and the partially observed tasks included: ``python train.py --algo mvrl --env ...``"""

import sb3_mvrl  # noqa: F401  (registers the partially observed task ids)
from sb3_mvrl.zoo import train

if __name__ == "__main__":
    train()
