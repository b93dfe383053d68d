"""Task categories: the grouping of per-task tables (category rows, category averages).

A benchmark adapter declares its categories (``core_policy.envs.get_benchmark(name)
.categories()``); published numbers bring theirs in the CSV's category column. RoboTwin2.0 is
not an embedded benchmark, so its seven-category grouping from the paper's appendix tables is
kept here as data, for imported RoboTwin numbers that come without a category column.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping

log = logging.getLogger(__name__)

DEFAULT_CATEGORY = "All"

# The paper's appendix (tab:robotwin_full), in its row order.
ROBOTWIN_GROUPS: dict[str, tuple[str, ...]] = {
    "Single-Arm Object Handling": (
        "adjust_bottle",
        "grab_roller",
        "shake_bottle",
        "shake_bottle_horizontally",
        "lift_pot",
        "dump_bin_bigbin",
        "hanging_mug",
    ),
    "Articulated Object Interaction": (
        "click_alarmclock",
        "click_bell",
        "open_laptop",
        "open_microwave",
        "turn_switch",
        "press_stapler",
        "rotate_QRcode",
    ),
    "Bimanual Handover": ("handover_block", "handover_mic"),
    "Pick & Transport": (
        "move_can_pot",
        "move_pillbottle_pad",
        "move_playingcard_away",
        "move_stapler_pad",
        "pick_diverse_bottles",
        "pick_dual_bottles",
        "put_bottles_dustbin",
        "put_object_cabinet",
    ),
    "Precise Placement": (
        "place_a2b_left",
        "place_a2b_right",
        "place_bread_basket",
        "place_bread_skillet",
        "place_burger_fries",
        "place_can_basket",
        "place_cans_plasticbox",
        "place_container_plate",
        "place_dual_shoes",
        "place_empty_cup",
        "place_fan",
        "place_mouse_pad",
        "place_object_basket",
        "place_object_scale",
        "place_object_stand",
        "place_phone_stand",
        "place_shoe",
    ),
    "Multi-Object Stacking": (
        "stack_blocks_two",
        "stack_blocks_three",
        "stack_bowls_two",
        "stack_bowls_three",
    ),
    "Tool Use & Fine-Grained Precision": (
        "beat_block_hammer",
        "stamp_seal",
        "scan_object",
        "blocks_Ranking_Size",
        "blocks_Ranking_RGB",
    ),
}
ROBOTWIN_CATEGORIES: dict[str, str] = {
    task: category for category, tasks in ROBOTWIN_GROUPS.items() for task in tasks
}


def benchmark_categories(benchmark: str | None) -> dict[str, str]:
    """Categories declared by an embedded benchmark adapter, or {} when it is not available.

    Building an adapter may need optional simulators; a report must still render without them,
    so an adapter that cannot be built here degrades to the other sources with a warning.
    """
    if not benchmark:
        return {}
    from core_policy.envs import BenchmarkPluginError, benchmark_names, get_benchmark

    try:
        known = benchmark in benchmark_names()
    except BenchmarkPluginError as e:  # two installed plugins claim one name
        log.warning("warning: %s; grouping by the other sources", e)
        known = False
    if known:
        try:
            return dict(get_benchmark(benchmark).categories())
        except (BenchmarkPluginError, ImportError, OSError, TypeError, ValueError) as e:
            # e.g. a simulator that is not installed here, or a dataset-only benchmark that
            # needs its path: the report still renders, and says why the grouping is coarser.
            log.warning(
                "warning: benchmark %r cannot list its task categories here (%s: %s); "
                "grouping by the other sources, else %r",
                benchmark,
                type(e).__name__,
                e,
                DEFAULT_CATEGORY,
            )
    if benchmark.lower().replace("_", "").replace(".", "") in {
        "robotwin",
        "robotwin2",
        "robotwin20",
    }:
        return dict(ROBOTWIN_CATEGORIES)
    return {}


def resolve_categories(
    tasks: Iterable[str],
    benchmark: str | None = None,
    reference: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """Map every task to a category, ordered as the table prints them.

    Precedence: the study's benchmark, then the category column of imported references, then
    the RoboTwin2.0 mapping, else ``All``. Tasks are grouped by category (in order of first
    appearance in the source that names them) and keep their source order within a category;
    tasks no source knows come last, in the study's order.
    """
    tasks = list(dict.fromkeys(tasks))
    sources = [benchmark_categories(benchmark), dict(reference or {}), ROBOTWIN_CATEGORIES]
    known: dict[str, tuple[int, int, str]] = {}  # task -> (source rank, position, category)
    for rank, source in enumerate(sources):
        for pos, (task, category) in enumerate(source.items()):
            if task not in known and category:
                known[task] = (rank, pos, category)
    unknown = [t for t in tasks if t not in known]
    if unknown and len(unknown) < len(tasks):
        log.warning(
            "warning: no source names a category for task(s) %s; they are grouped under %r",
            ", ".join(unknown),
            DEFAULT_CATEGORY,
        )
    ordered = sorted((t for t in tasks if t in known), key=lambda t: known[t][:2])
    mapping = {t: known[t][2] for t in ordered} | {t: DEFAULT_CATEGORY for t in unknown}
    category_order = list(dict.fromkeys(mapping.values()))
    return {t: c for cat in category_order for t, c in mapping.items() if c == cat}
