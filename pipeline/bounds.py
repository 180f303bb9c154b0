"""Floors and limits: the numbers below which a build means nothing, above which it cannot fit.

One rule for a meaningless build (issue 20.4): a stage whose evacuees, vehicles, usable
zones or joined population fall below a floor stops there, in one line that gives the
number found, the floor and the setting that holds it, instead of publishing an empty
plan minutes later.  And one rule for resources (issue 20.6): before a stage allocates
memory in proportion to what an input says (raster cells, persons, vehicles, link-steps),
the amount is compared with a limit here and the build stops naming that limit, instead
of being killed by the kernel without a word.

The floors are settings (``people.min_evacuees``, ``people.max_unjoined_share``,
``traffic.min_vehicles``, ``traffic.max_unplaced_share``, ``zones.min_usable_share``);
the limits are the constants below, sized for a machine of a few GB (the paper's case
needs well under 1 % of each).
"""

from __future__ import annotations

from os import PathLike

from pipeline.errors import InputError

__all__ = [
    "MAX_RASTER_CELLS", "MAX_VEHICLES", "MAX_LINK_STEPS", "at_least", "share_at_least", "share_at_most",
    "within_limit",
]

#: cells of one raster window read, or of the working grid (float64: 800 MB at the limit)
MAX_RASTER_CELLS = 100_000_000
#: vehicles of one evacuation (the paper's case: 103,000)
MAX_VEHICLES = 5_000_000
#: links x steps of the traffic result (float64: 1.6 GB at the limit; SF: 760,000)
MAX_LINK_STEPS = 200_000_000


def _num(value: float) -> str:
    return f"{value:,.0f}" if abs(value) >= 10 or float(value).is_integer() else f"{value:.3g}"


def at_least(
    value: float, floor: float, *, what: str, setting: str, detail: str = "",
    path: str | PathLike[str] | None = None,
) -> None:
    """InputError unless ``value >= floor``: '<what> is <value>, below the floor <floor> (<setting>)'."""
    if not value >= floor:  # NaN fails too
        more = f"; {detail}" if detail else ""
        raise InputError(
            f"{what} is {_num(value)}, below the floor of {_num(floor)} ({setting}): the build would mean "
            f"nothing{more}",
            path=path,
            field=setting,
        )


def share_at_most(
    part: float, whole: float, ceiling: float, *, what: str, setting: str, detail: str = "",
) -> None:
    """InputError if ``part / whole > ceiling``: '<part> of <whole> <what> (<x> %), above the <c> % accepted'."""
    share = part / whole if whole > 0 else 0.0
    if share > ceiling:
        more = f": {detail}" if detail else ""
        raise InputError(
            f"{_num(part)} of {_num(whole)} {what} ({100 * share:.1f} %), above the {100 * ceiling:g} % accepted "
            f"({setting}){more}",
            field=setting,
        )


def share_at_least(
    part: float, whole: float, floor: float, *, what: str, setting: str, detail: str = "",
) -> None:
    """InputError if ``part / whole < floor``: 'only <part> of <whole> <what> (<x> %), below the floor of <f> %'."""
    share = part / whole if whole > 0 else 0.0
    if share < floor:
        more = f"; {detail}" if detail else ""
        raise InputError(
            f"only {_num(part)} of {_num(whole)} {what} ({100 * share:.1f} %), below the floor of {100 * floor:g} % "
            f"({setting}): the build would mean nothing{more}",
            field=setting,
        )


def within_limit(
    amount: float, limit: int, *, what: str, limit_name: str, hint: str = "",
    path: str | PathLike[str] | None = None, field: str | None = None,
) -> None:
    """InputError if ``amount`` exceeds a resource limit, naming the limit (``pipeline.bounds.<name>``)."""
    if not amount <= limit:
        more = f"; {hint}" if hint else ""
        raise InputError(
            f"{what}: {_num(amount)}, above the limit of {limit:,} (pipeline.bounds.{limit_name}); "
            f"refused before allocating it{more}",
            path=path,
            field=field or limit_name,
        )
