"""The predictive anchor (paper Sec. "Stage I"): a tiny V-JEPA, Stage I LoRA, features, probes.

* :mod:`.vit` - ``JEPAConfig``, tubelet ViT ``Encoder``, masked ``Predictor``;
* :mod:`.masks` - V-JEPA multi-block masks (unbiased placement);
* :mod:`.model` - ``JEPA``: EMA target encoder, L1 on LayerNorm'd targets;
* :mod:`.lora` - LoRA on the attention projections, ``merge_lora``;
* :mod:`.suite_videos` - dm_control-suite videos (the base pretraining domain);
* :mod:`.robot_frames` - UR5 clips of both cameras at 7:3 (Stage I data);
* :mod:`.features` - ``load_feature_extractor(artifact_dir).encode(frames)``;
* :mod:`.vjepa2` - the same interface around transformers' ``VJEPA2Model`` (extra ``vjepa2``);
* :mod:`.probes` - ridge probes (paper Table ``tab:probe_ablation``);
* :mod:`.stages` - pipeline stages ``suite``, ``jepa``, ``jepa-lora``; :mod:`.bench` - ``bench jepa``.

Importing this package imports neither MuJoCo nor transformers.
"""

from leapbot_lite.jepa.features import FeatureExtractor, load_feature_extractor
from leapbot_lite.jepa.vit import JEPAConfig

__all__ = ["FeatureExtractor", "JEPAConfig", "load_feature_extractor"]
