"""The plans of D4RL's ``kitchen-mixed`` data: one four-task plan per Relay Policy Learning log folder.

D4RL builds ``kitchen-complete``, ``-partial`` and ``-mixed`` from the same teleoperation logs;
each log folder is one plan (four tasks in a fixed order over the kitchen's 7 objects).
``kitchen-mixed`` uses every folder and scores microwave, kettle, bottom burner and light
switch, a chain that **no folder plays**: every link of it is shown somewhere, the whole never.
The mixed-like play profile (``helios/kitchen-mixed-v0``) draws its episodes from these plans.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

#: Words of the log folder names, in FrankaKitchen-v1's task spelling.
FOLDER_WORDS: dict[str, str] = {
    "microwave": "microwave",
    "kettle": "kettle",
    "bottomknob": "bottom burner",
    "topknob": "top burner",
    "switch": "light switch",
    "slide": "slide cabinet",
    "hinge": "hinge cabinet",
}

#: The 25 log folders of ``kitchen_demos_multitask`` (``microwave_bottomknob_switch_slide`` twice:
#: two folders hold that plan).
MIXED_FOLDERS: tuple[str, ...] = (
    "kettle_bottomknob_hinge_slide",
    "kettle_bottomknob_switch_slide",
    "kettle_switch_hinge_slide",
    "kettle_topknob_bottomknob_slide",
    "kettle_topknob_switch_slide",
    "microwave_bottomknob_hinge_slide",
    "microwave_bottomknob_switch_slide",
    "microwave_bottomknob_switch_slide",
    "microwave_kettle_bottomknob_hinge",
    "microwave_kettle_bottomknob_slide",
    "microwave_kettle_hinge_slide",
    "microwave_kettle_switch_slide",
    "microwave_kettle_topknob_hinge",
    "microwave_kettle_topknob_switch",
    "microwave_topknob_bottomknob_hinge",
    "microwave_topknob_bottomknob_slide",
    "topknob_bottomknob_switch_slide",
    "topknob_bottomknob_hinge_slide",
    "kettle_bottomknob_switch_hinge",
    "kettle_topknob_bottomknob_hinge",
    "kettle_topknob_bottomknob_switch",
    "microwave_kettle_switch_hinge",
    "microwave_switch_hinge_slide",
    "microwave_topknob_bottomknob_switch",
    "microwave_topknob_switch_hinge",
)


def folder_plan(folder: str) -> tuple[str, ...]:
    """The task order a log folder's name spells (``microwave_kettle_switch_slide`` -> 4 tasks)."""
    return tuple(FOLDER_WORDS[word] for word in folder.split("_"))


#: One plan per folder, in folder order (a plan held by two folders appears twice, so drawing
#: uniformly from this tuple draws plans as often as D4RL's folders hold them).
MIXED_PLANS: tuple[tuple[str, ...], ...] = tuple(folder_plan(f) for f in MIXED_FOLDERS)


def links(chain: Sequence[str]) -> list[tuple[str, str]]:
    """Consecutive pairs of ``chain`` (``a, b, c`` -> ``(a, b), (b, c)``)."""
    return list(itertools.pairwise(chain))
