from sb3_mvrl.mvrl.mvrl import MVRL
from sb3_mvrl.mvrl.policies import MlpMultiViewPolicy, MultiViewPolicy

__all__ = ["MVRL", "MlpMultiViewPolicy", "MultiViewPolicy"]
