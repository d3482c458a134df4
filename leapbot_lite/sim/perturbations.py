"""Seven LIBERO-Plus perturbation axes (paper Table 3), each with a severity in [0, 1].

=========== =====================================================================
axis        what it changes (and nothing else)
=========== =====================================================================
camera      pose and field of view of the third-person camera (``cam_pos/quat/fovy``)
robot       the arm's initial joint configuration (offsets around ``home``)
language    the instruction (paraphrases of growing distance from the template)
lighting    light colours/intensity/position and the headlight (``light_*``, ``vis.headlight``)
background  colour and material (texture) of the table and the floor (``geom_rgba/matid``)
noise       Gaussian noise on the observed images and proprioception (not on the state)
layout      object placement region, orientations and 0-3 extra distractor objects
=========== =====================================================================

Every axis draws from its own random stream ``default_rng([seed, 100 + axis index])`` so turning
one axis on never changes what another axis (or the nominal episode) samples. Model fields are
reset to their nominal values and edited in place at each reset: no MJCF recompile.
"""

from __future__ import annotations

import math

import numpy as np

from leapbot_lite.config import check, parse_assignments

PERTURBATION_AXES = ("camera", "robot", "language", "lighting", "background", "noise", "layout")

# Maximum offsets at severity 1.
ROBOT_JOINT_SPREAD = np.array([0.35, 0.25, 0.25, 0.35, 0.35, 0.6])   # rad
CAMERA_AZIMUTH, CAMERA_ELEVATION, CAMERA_DISTANCE, CAMERA_FOVY = 0.45, 0.2, 0.2, 10.0
IMAGE_NOISE_STD, PROPRIO_NOISE_STD = 30.0, 0.03   # uint8 levels, rad / opening fraction

PARAPHRASES = (
    ("put the {f} in the {c}",),
    ("place the {f} in the {c}", "put the {f} into the {c}", "move the {f} to the {c}"),
    ("pick up the {col} {f} and drop it in the {c}", "could you put the {f} in the {c}?",
     "the {f} goes in the {c}", "transfer the {f} into the {c}"),
    ("into the {c}, please place the {f}", "i would like the {f} to end up inside the {c}",
     "grab the {f} off the table and leave it in the {c}",
     "take that {col} fruit, the {f}, and set it down in the {c}"),
)


def validate_perturb(perturb: dict | None) -> dict[str, float]:
    """Checked copy of ``{axis: severity}``; unknown axes or severities outside [0, 1] raise."""
    perturb = dict(perturb or {})
    for axis, level in perturb.items():
        check(axis in PERTURBATION_AXES, "perturb", f"axes from {PERTURBATION_AXES}", axis)
        check(isinstance(level, (int, float)) and 0.0 <= float(level) <= 1.0,
              f"perturb[{axis!r}]", "a severity in [0, 1]", level)
    return {a: float(v) for a, v in perturb.items() if float(v) > 0.0}


def parse_perturb(items: list[str] | None) -> dict[str, float]:
    """``["lighting=0.5", "camera=1"]`` -> ``{"lighting": 0.5, "camera": 1.0}`` (validated; the
    ``--perturb AXIS=LEVEL`` of ``leapbot eval``, ``leapbot demos`` and ``leapbot expert``)."""
    out: dict[str, float] = {}
    for axis, level in parse_assignments(items or [], "--perturb", "AXIS=LEVEL").items():
        check(axis in PERTURBATION_AXES, "--perturb axis", f"one of {PERTURBATION_AXES}", axis)
        try:
            value = float(level)
        except ValueError:
            value = float("nan")
        check(0.0 <= value <= 1.0, f"--perturb {axis}", "a level in [0, 1]", level)
        out[axis] = value
    return out


def axis_rng(seed: int, axis: str) -> np.random.Generator:
    return np.random.default_rng([seed, 100 + PERTURBATION_AXES.index(axis)])


def instruction(fruit: str, container: str, colour: str, severity: float,
                rng: np.random.Generator) -> str:
    """The episode instruction; with probability ``severity`` a paraphrase of level
    ``ceil(3 * severity)`` (1 = light rewording ... 3 = reordered, verbose)."""
    level = 0
    if severity > 0 and rng.random() < severity:
        level = max(1, math.ceil(3 * severity))
    templates = PARAPHRASES[level]
    t = templates[int(rng.integers(len(templates)))]
    text = t.format(f=fruit, c=container, col=colour)
    if container == "plate":   # things go *on* a plate
        for a, b in ((" in the plate", " on the plate"), ("into the plate", "onto the plate"),
                     ("inside the plate", "on the plate"), ("to the plate", "onto the plate")):
            text = text.replace(a, b)
    return text


class ModelPerturber:
    """Holds the nominal values of every model field an axis may edit and applies the axes."""

    def __init__(self, model: mujoco.MjModel, table_materials: tuple[str, ...],
                 floor_materials: tuple[str, ...]):
        self.model = model
        self.cam = model.camera("third").id
        # (geom id, material ids) of the table and the floor, recoloured by ``background``
        self.surfaces = [(model.geom(g).id, [model.material(n).id for n in mats])
                         for g, mats in (("table", table_materials), ("floor", floor_materials))]
        fields = ("cam_pos", "cam_quat", "cam_fovy", "light_pos", "light_dir", "light_diffuse",
                  "light_ambient", "light_specular", "geom_rgba", "geom_matid")
        self.nominal = {f: getattr(model, f).copy() for f in fields}
        hl = model.vis.headlight
        self.nominal_headlight = (hl.ambient.copy(), hl.diffuse.copy())

    def restore(self) -> None:
        for f, value in self.nominal.items():
            getattr(self.model, f)[:] = value
        hl = self.model.vis.headlight
        hl.ambient[:], hl.diffuse[:] = self.nominal_headlight

    def apply(self, perturb: dict[str, float], seed: int, cam_target: np.ndarray) -> None:
        """Restore nominal fields, then apply the model-level axes (camera, lighting,
        background)."""
        self.restore()
        if "camera" in perturb:
            self._camera(perturb["camera"], axis_rng(seed, "camera"), cam_target)
        if "lighting" in perturb:
            self._lighting(perturb["lighting"], axis_rng(seed, "lighting"))
        if "background" in perturb:
            self._background(perturb["background"], axis_rng(seed, "background"))

    def _camera(self, s: float, rng: np.random.Generator, target: np.ndarray) -> None:
        from leapbot_lite.sim.world import look_at_quat

        m = self.model
        pos = self.nominal["cam_pos"][self.cam] - target
        r = np.linalg.norm(pos)
        az = math.atan2(pos[1], pos[0]) + s * CAMERA_AZIMUTH * rng.uniform(-1, 1)
        el = math.asin(pos[2] / r) + s * CAMERA_ELEVATION * rng.uniform(-1, 1)
        r *= 1.0 + s * CAMERA_DISTANCE * rng.uniform(-1, 1)
        new = target + r * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                                     math.sin(el)])
        aim = target + s * rng.uniform(-0.05, 0.05, 3)
        m.cam_pos[self.cam] = new
        m.cam_quat[self.cam] = look_at_quat(new, aim)
        fovy = self.nominal["cam_fovy"][self.cam]
        m.cam_fovy[self.cam] = fovy + s * CAMERA_FOVY * rng.uniform(-1, 1)

    def _lighting(self, s: float, rng: np.random.Generator) -> None:
        m = self.model
        for i in range(m.nlight):
            gain = 1.0 + s * rng.uniform(-0.75, 0.6)
            tint = 1.0 + s * rng.uniform(-0.35, 0.35, 3)
            m.light_diffuse[i] = np.clip(self.nominal["light_diffuse"][i] * gain * tint, 0, 1)
            m.light_specular[i] = np.clip(self.nominal["light_specular"][i] * gain, 0, 1)
            m.light_pos[i] = self.nominal["light_pos"][i] + s * rng.uniform(-0.6, 0.6, 3)
            d = self.nominal["light_dir"][i] + s * rng.uniform(-0.5, 0.5, 3)
            d[2] = min(d[2], -0.3)
            m.light_dir[i] = d / np.linalg.norm(d)
        amb = 1.0 + s * rng.uniform(-0.7, 0.5)
        m.vis.headlight.ambient[:] = np.clip(self.nominal_headlight[0] * amb, 0, 1)
        dif = 1.0 + s * rng.uniform(-0.7, 0.5)
        m.vis.headlight.diffuse[:] = np.clip(self.nominal_headlight[1] * dif, 0, 1)

    def _background(self, s: float, rng: np.random.Generator) -> None:
        m = self.model
        for gid, mats in self.surfaces:
            if rng.random() < s:
                m.geom_matid[gid] = mats[int(rng.integers(len(mats)))]
            colour = rng.uniform(0.15, 1.0, 3)
            m.geom_rgba[gid, :3] = (1 - s) * self.nominal["geom_rgba"][gid, :3] + s * colour


def robot_init(home: np.ndarray, severity: float, seed: int) -> np.ndarray:
    """Initial arm joints (6,): ``home`` plus offsets of up to ``severity * ROBOT_JOINT_SPREAD``."""
    if severity <= 0:
        return home.copy()
    return home + severity * ROBOT_JOINT_SPREAD * axis_rng(seed, "robot").uniform(-1, 1, 6)


class SensorNoise:
    """Additive Gaussian noise on images (uint8 levels) and proprioception, ``std ∝ severity``."""

    def __init__(self, severity: float, seed: int):
        self.s = severity
        self.rng = axis_rng(seed, "noise")

    def image(self, img: np.ndarray) -> np.ndarray:  # (H, W, 3) uint8 -> same
        if self.s <= 0:
            return img
        noisy = img.astype(np.float32) + self.rng.normal(0, IMAGE_NOISE_STD * self.s, img.shape)
        return np.clip(noisy, 0, 255).astype(np.uint8)

    def proprio(self, p: np.ndarray) -> np.ndarray:  # (7,) float32 -> same
        if self.s <= 0:
            return p
        return (p + self.rng.normal(0, PROPRIO_NOISE_STD * self.s, p.shape)).astype(np.float32)
