"""The Isotropic Semantic Autoencoder (paper "Diffusion-Friendly Semantic Autoencoding").

* :mod:`~leapbot_lite.isae.model` - :class:`ISAEConfig`, :class:`ISAE` (encode / decode / loss);
* :mod:`~leapbot_lite.isae.sigreg` - the sliced Epps-Pulley regulariser (floor ~1.05, not 0);
* :mod:`~leapbot_lite.isae.isotropy` - diagnostics of any ``(n, d)`` sample set;
* :mod:`~leapbot_lite.isae.compare` - raw tokens vs KL-only vs KL + SIGReg (Table 4 ablation);
* :mod:`~leapbot_lite.isae.stages` - pipeline stage ``isae`` and :func:`load_isae`;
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
