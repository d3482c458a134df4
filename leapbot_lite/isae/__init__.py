"""The Isotropic Semantic Autoencoder (paper "Diffusion-Friendly Semantic Autoencoding"): the
model, the SIGReg regulariser, isotropy diagnostics and the Table 4 comparison, stage ``isae``.
"""

from leapbot_lite.isae.isotropy import isotropy_report
from leapbot_lite.isae.model import ISAE, ISAEConfig, beta_at
from leapbot_lite.isae.sigreg import SIGReg, SIGRegConfig, epps_pulley, gaussian_floor
from leapbot_lite.isae.stages import load_isae

__all__ = [
    "ISAE",
    "ISAEConfig",
    "SIGReg",
    "SIGRegConfig",
    "beta_at",
    "epps_pulley",
    "gaussian_floor",
    "isotropy_report",
    "load_isae",
]
