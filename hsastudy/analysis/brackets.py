"""Where a panel's significance brackets go (pure: no plotting).

A bracket joins two boxes at positions i < j and carries its mark ("*", "**", "***" or "n.s.")
above its middle. Brackets are stacked in levels: the shorter spans first, each one level above
every bracket already placed whose span meets its own (touching ends included). So two brackets
on one level never share an x, and a mark, centred on its own bracket, is only ever below
brackets of higher levels: with a level step taller than a mark, no mark touches another bracket
(`figures` draws them so, and tests it from the drawn artists' extents).
"""

from __future__ import annotations

from dataclasses import dataclass

from hsastudy.analysis.formatting import stars
from hsastudy.errors import HsaStudyError


@dataclass(frozen=True)
class Bracket:
    """One bracket: conditions a and b at box indices i < j (0-based), its level (0 = lowest)
    and its mark."""

    a: str
    b: str
    i: int
    j: int
    level: int
    mark: str


def stack(pairs: list[tuple[str, str, str]], order: list[str]) -> list[Bracket]:
    """Brackets for (a, b, mark) over the boxes in `order`, with their levels."""
    spans = []
    for a, b, mark in pairs:
        if a not in order or b not in order or a == b:
            raise HsaStudyError(f"no bracket between {a!r} and {b!r} over {order}")
        i, j = sorted((order.index(a), order.index(b)))
        spans.append((j - i, i, j, a, b, mark))
    placed: list[Bracket] = []
    for _, i, j, a, b, mark in sorted(spans):
        below = [p.level for p in placed if p.i <= j and i <= p.j]
        placed.append(Bracket(a, b, i, j, max(below, default=-1) + 1, mark))
    return placed


def panel_brackets(result: dict, order: list[str]) -> list[Bracket]:
    """A measure's brackets (`stats.analyse_measure` result) over the boxes drawn, in order:
    each significant Tukey pair with its APA mark; when the corrected omnibus is not
    significant, one "n.s." bracket over every box instead; none when it was not tested."""
    if "anova" not in result or len(order) < 2:
        return []
    if not result.get("significant"):
        return stack([(order[0], order[-1], "n.s.")], order)
    pairs = [
        (t["a"], t["b"], stars(t["p"]))
        for t in result.get("posthoc", [])
        if t["significant"] and t["a"] in order and t["b"] in order
    ]
    return stack(pairs, order)


def levels(brackets: list[Bracket]) -> int:
    """How many levels the brackets take (0 without brackets)."""
    return max((b.level for b in brackets), default=-1) + 1
