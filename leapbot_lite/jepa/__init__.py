"""The predictive anchor (paper Sec. "Stage I"): a tiny V-JEPA, Stage I LoRA, features, probes.

Importing this package imports neither MuJoCo nor transformers.
"""

from leapbot_lite.jepa.features import FeatureExtractor, load_feature_extractor
from leapbot_lite.jepa.vit import JEPAConfig

__all__ = ["FeatureExtractor", "JEPAConfig", "load_feature_extractor"]
