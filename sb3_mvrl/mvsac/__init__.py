from sb3_mvrl.mvsac.mvsac import MVSAC
from sb3_mvrl.mvsac.policies import MlpMultiViewPolicy, MultiViewSACPolicy

__all__ = ["MVSAC", "MlpMultiViewPolicy", "MultiViewSACPolicy"]
