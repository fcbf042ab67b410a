"""The arms the project knows by name: the paper's planar 3R arm and the spatial study's Panda.

``arm_description(name)`` returns the description (cached); ``is_planar(name)``. Any other
serial chain comes in through ``from_urdf`` (``rnsfmu build --urdf FILE --root LINK --tip LINK``).
"""
from __future__ import annotations

import functools

from .description import ArmDescription, DescriptionError, panda, paper_arm

ARMS = {
    "paper3r": ("the paper's planar 3R arm (Sec. 5.1)", paper_arm),
    "panda": ("Franka Emika Panda, panda_link0 -> panda_hand_tcp, ready pose", lambda: panda(tip="panda_hand_tcp")),
}


@functools.lru_cache(maxsize=None)
def arm_description(name: str) -> ArmDescription:
    if name not in ARMS:
        raise DescriptionError(f"unknown arm {name!r}; valid: {', '.join(ARMS)}")
    return ARMS[name][1]()


def is_planar(name: str) -> bool:
    return arm_description(name).plane is not None
