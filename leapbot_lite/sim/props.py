"""Fruit props, containers, distractors and the table, as MJCF snippets built from primitives.

Fruits are free bodies (each body frame sits at the fruit's grasp point): a curved banana (a
chain of three capsules), an orange and an apple (spheres), and a starfruit whose cross-section
is a six-pointed star (three boxes around a cylinder). Containers are heavy free bodies (so that
an episode's whole layout lives in ``qpos``, which the viewer replays): a blue bowl, a wicker
basket and a white plate.
Distractors are free bodies parked off the table unless the ``layout`` perturbation uses them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Fruit:
    name: str           # word used in instructions
    rest_z: float       # height of the body frame above the table when resting
    width: float        # grasp width across the fingers (m)
    grasp_symmetry: float  # yaw period of equivalent grasps (rad)
    radius: float       # footprint radius used for layout spacing (m)
    colour: str         # colour word for paraphrases


@dataclass(frozen=True)
class Container:
    name: str
    inner_radius: float   # success region (circle or square half-size) around the centre
    square: bool
    floor_z: float        # height of the floor top
    rim_z: float          # height of the rim
    radius: float         # footprint radius for layout spacing


FRUITS = {
    "banana": Fruit("banana", 0.016, 0.032, math.pi, 0.085, "yellow"),
    "orange": Fruit("orange", 0.032, 0.064, math.pi, 0.045, "orange"),
    "apple": Fruit("apple", 0.030, 0.060, math.pi, 0.045, "red"),
    "starfruit": Fruit("starfruit", 0.0175, 0.060, math.pi / 3, 0.045, "green"),
}
CONTAINERS = {
    "blue bowl": Container("blue bowl", 0.085, False, 0.008, 0.05, 0.10),
    "basket": Container("basket", 0.085, True, 0.008, 0.055, 0.13),
    "plate": Container("plate", 0.090, False, 0.01, 0.02, 0.105),
}
DISTRACTORS = ("cube", "can", "ball")
CONTAINER_MASS = 1.5   # kg: heavy enough not to move when a fruit drops in


def body_name(obj: str) -> str:
    """MJCF body name of a fruit/container/distractor."""
    return obj.replace(" ", "_")


def _fruit_geoms(name: str) -> str:
    g = 'class="fruit"'
    if name == "banana":
        r, h, ang = 0.016, 0.024, 0.5   # capsule radius, half length, bend per segment
        parts = [f'<geom name="banana_mid" type="capsule" size="{r}" fromto="{-h} 0 0 {h} 0 0" '
                 f'rgba="0.95 0.82 0.15 1" mass="0.05" {g}/>']
        for s, side in ((-1, "l"), (1, "r")):
            x1, x2 = s * h, s * (h + 2 * h * math.cos(ang))
            y2 = 2 * h * math.sin(ang)
            parts.append(f'<geom name="banana_{side}" type="capsule" size="{r * 0.9:.4f}" '
                         f'fromto="{x1:.4f} 0 -0.0017 {x2:.4f} {y2:.4f} -0.0017" '
                         f'rgba="0.92 0.77 0.1 1" mass="0.035" {g}/>')
        parts.append(f'<geom name="banana_tip" type="sphere" size="0.006" '
                     f'pos="{-(h + 2 * h * math.cos(ang)):.4f} {2 * h * math.sin(ang):.4f} 0" '
                     f'rgba="0.3 0.22 0.05 1" contype="0" conaffinity="0" mass="0.001"/>')
        return "\n".join(parts)
    if name == "orange":
        return (f'<geom name="orange_geom" type="sphere" size="0.032" rgba="1 0.55 0.05 1" '
                f'mass="0.15" {g}/>')
    if name == "apple":
        return (f'<geom name="apple_geom" type="sphere" size="0.030" rgba="0.8 0.08 0.08 1" '
                f'mass="0.14" {g}/>\n'
                '<geom name="apple_stem" type="cylinder" size="0.003 0.008" pos="0 0 0.032" '
                'rgba="0.35 0.2 0.05 1" contype="0" conaffinity="0" mass="0.001"/>')
    if name == "starfruit":
        parts = ['<geom name="starfruit_core" type="cylinder" size="0.018 0.0175" '
                 f'rgba="0.75 0.85 0.2 1" mass="0.03" {g}/>']
        for i in range(3):
            a = i * math.pi / 3
            parts.append(f'<geom name="starfruit_fin{i}" type="box" size="0.03 0.008 0.0175" '
                         f'quat="{math.cos(a / 2):.4f} 0 0 {math.sin(a / 2):.4f}" '
                         f'rgba="0.8 0.88 0.25 1" mass="0.02" {g}/>')
        return "\n".join(parts)
    raise KeyError(name)


def fruit_xml(name: str) -> str:
    b = body_name(name)
    return (f'<body name="{b}" pos="0 0 0.1"><freejoint name="{b}_joint"/>'
            f'{_fruit_geoms(name)}</body>')


def _ring(prefix: str, radius: float, n: int, half_h: float, z: float, thick: float,
          rgba: str) -> list[str]:
    half_w = radius * math.sin(math.pi / n) * 1.1
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        out.append(f'<geom name="{prefix}_w{i}" type="box" size="{thick} {half_w:.4f} {half_h}" '
                   f'pos="{radius * math.cos(a):.4f} {radius * math.sin(a):.4f} {z}" '
                   f'quat="{math.cos(a / 2):.4f} 0 0 {math.sin(a / 2):.4f}" rgba="{rgba}" '
                   'class="container"/>')
    return out


def container_xml(name: str) -> str:
    b = body_name(name)
    c = CONTAINERS[name]
    if name == "blue bowl":
        rgba = "0.15 0.3 0.85 1"
        parts = [f'<geom name="{b}_floor" type="cylinder" size="0.095 0.004" pos="0 0 0.004" '
                 f'rgba="{rgba}" class="container"/>']
        parts += _ring(b, 0.097, 10, (c.rim_z - 0.008) / 2, (c.rim_z + 0.008) / 2, 0.004, rgba)
    elif name == "basket":
        rgba, s, h = "0.62 0.42 0.2 1", 0.095, (c.rim_z - 0.008) / 2
        parts = [f'<geom name="{b}_floor" type="box" size="{s} {s} 0.004" pos="0 0 0.004" '
                 f'rgba="{rgba}" class="container"/>']
        for i, (x, y, sx, sy) in enumerate(((s, 0, 0.004, s), (-s, 0, 0.004, s),
                                            (0, s, s, 0.004), (0, -s, s, 0.004))):
            parts.append(f'<geom name="{b}_w{i}" type="box" size="{sx} {sy} {h}" '
                         f'pos="{x} {y} {0.008 + h}" rgba="{rgba}" class="container"/>')
    elif name == "plate":
        rgba = "0.93 0.93 0.9 1"
        parts = [f'<geom name="{b}_floor" type="cylinder" size="0.102 0.005" pos="0 0 0.005" '
                 f'rgba="{rgba}" class="container"/>']
        parts += _ring(b, 0.102, 10, 0.005, 0.015, 0.004, rgba)
    else:
        raise KeyError(name)
    return (f'<body name="{b}" pos="0 0 0"><freejoint name="{b}_joint"/>'
            f'<inertial pos="0 0 0.01" mass="{CONTAINER_MASS}" diaginertia="0.01 0.01 0.02"/>'
            f'{"".join(parts)}</body>')


def distractor_xml(i: int, name: str) -> str:
    b = body_name(name)
    x = 3.0 + 0.3 * i   # parked on the floor, out of every camera's view
    geom = {"cube": 'type="box" size="0.022 0.022 0.022" rgba="0.7 0.1 0.7 1"',
            "can": 'type="cylinder" size="0.025 0.04" rgba="0.1 0.7 0.3 1"',
            "ball": 'type="sphere" size="0.025" rgba="0.1 0.8 0.8 1"'}[name]
    return (f'<body name="{b}" pos="{x} -2 -0.7"><freejoint name="{b}_joint"/>'
            f'<geom name="{b}_geom" {geom} mass="0.08" class="fruit"/></body>')


DISTRACTOR_REST_Z = {"cube": 0.022, "can": 0.04, "ball": 0.025}
