"""sb3-mvrl: multi-view reinforcement learning for Stable-Baselines3."""

from sb3_mvrl import envs  # noqa: F401  (registers the partially observed task ids)
from sb3_mvrl.common.buffers import MultiViewReplayBuffer
from sb3_mvrl.mvrl import MVRL, MlpMultiViewPolicy, MultiViewPolicy
from sb3_mvrl.mvsac import MVSAC, MultiViewSACPolicy
from sb3_mvrl.version import __version__

__all__ = [
    "MVRL",
    "MVSAC",
    "MlpMultiViewPolicy",
    "MultiViewPolicy",
    "MultiViewReplayBuffer",
    "MultiViewSACPolicy",
    "__version__",
]
