"""MetaWorld task metadata: difficulty categories, goal visibility, quickstart recommendations.

Kept apart from the simulator adapter so that reports and specs can read it without MuJoCo.
"""

from __future__ import annotations

# Difficulty split used by DP3 (Ze et al. 2024, appendix), taken from Seo et al. 2022 "Masked
# World Models for Visual Control": 28 easy, 11 medium, 6 hard, 5 very hard tasks.
_SPLIT: dict[str, tuple[str, ...]] = {
    "easy": (
        "button-press", "button-press-topdown", "button-press-topdown-wall", "button-press-wall",
        "coffee-button", "dial-turn", "door-close", "door-lock", "door-open", "door-unlock",
        "drawer-close", "drawer-open", "faucet-close", "faucet-open", "handle-press",
        "handle-press-side", "handle-pull", "handle-pull-side", "lever-pull", "plate-slide",
        "plate-slide-back", "plate-slide-back-side", "plate-slide-side", "reach", "reach-wall",
        "window-close", "window-open", "peg-unplug-side",
    ),
    "medium": (
        "basketball", "bin-picking", "box-close", "coffee-pull", "coffee-push", "hammer",
        "peg-insert-side", "push-wall", "soccer", "sweep", "sweep-into",
    ),
    "hard": ("assembly", "hand-insert", "pick-out-of-hole", "pick-place", "push", "push-back"),
    "very_hard": ("shelf-place", "disassemble", "stick-pull", "stick-push", "pick-place-wall"),
}  # fmt: skip

# MetaWorld's own order of its 50 v3 tasks (metaworld.ALL_V3_ENVIRONMENTS, checked by a test),
# so that listing and validating tasks never imports the simulator.
ALL_V3_TASKS: tuple[str, ...] = (
    "assembly-v3", "basketball-v3", "bin-picking-v3", "box-close-v3", "button-press-topdown-v3",
    "button-press-topdown-wall-v3", "button-press-v3", "button-press-wall-v3",
    "coffee-button-v3", "coffee-pull-v3", "coffee-push-v3", "dial-turn-v3", "disassemble-v3",
    "door-close-v3", "door-lock-v3", "door-open-v3", "door-unlock-v3", "hand-insert-v3",
    "drawer-close-v3", "drawer-open-v3", "faucet-open-v3", "faucet-close-v3", "hammer-v3",
    "handle-press-side-v3", "handle-press-v3", "handle-pull-side-v3", "handle-pull-v3",
    "lever-pull-v3", "pick-place-wall-v3", "pick-out-of-hole-v3", "pick-place-v3",
    "plate-slide-v3", "plate-slide-side-v3", "plate-slide-back-v3", "plate-slide-back-side-v3",
    "peg-insert-side-v3", "peg-unplug-side-v3", "soccer-v3", "stick-push-v3", "stick-pull-v3",
    "push-v3", "push-wall-v3", "push-back-v3", "reach-v3", "reach-wall-v3", "shelf-place-v3",
    "sweep-into-v3", "sweep-v3", "window-open-v3", "window-close-v3",
)  # fmt: skip

CATEGORY_ORDER: tuple[str, ...] = ("easy", "medium", "hard", "very_hard")

DIFFICULTY: dict[str, str] = {f"{t}-v3": cat for cat, ts in _SPLIT.items() for t in ts}
"""task name (with -v3) -> "easy" | "medium" | "hard" | "very_hard"."""

GOAL_NOT_IN_CLOUD: frozenset[str] = frozenset(
    f"{t}-v3"
    for t in (
        "reach",
        "reach-wall",
        "push",
        "push-wall",
        "push-back",
        "pick-place",
        "pick-place-wall",
        "pick-out-of-hole",
        "coffee-pull",
        "stick-pull",
        "stick-push",
        "hand-insert",
    )
)
"""Tasks whose goal is randomized per episode and marked only by an invisible site (or a hole in
the table, which the camera does not see): no ray hits within 4 cm of it at reset, and it moves
relative to the object across seeds. A policy on point cloud + DP3's 9-d state cannot know where
the goal is and can only learn the average target. Articulated-object tasks (drawers, doors,
handles, faucets, windows, ...) have their goal implied by the visible object and are not listed.
"""

QUICKSTART_TASKS: tuple[str, ...] = (
    "button-press-topdown-v3",
    "drawer-open-v3",
    "handle-press-v3",
    "door-open-v3",
    "faucet-open-v3",
    "window-open-v3",
)
"""Easy tasks whose target is visible in the cloud, with short expert demos (30-120 steps) and an
expert that succeeds every time: the recommended tasks for a first study on a CPU."""
