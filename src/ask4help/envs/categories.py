"""Target categories by name or index, the same rule for every world."""

from __future__ import annotations

from collections.abc import Sequence

from ask4help.errors import UnknownChoiceError


def index_in(categories: Sequence[str], name_or_index: str | int) -> int:
    """Index of a category given its name ("red ball") or index (an int, or its digits); a one-line
    error naming the categories otherwise."""
    if isinstance(name_or_index, int) or (isinstance(name_or_index, str) and name_or_index.isdigit()):
        i = int(name_or_index)
        if 0 <= i < len(categories):
            return i
    elif name_or_index in categories:
        return list(categories).index(name_or_index)
    raise UnknownChoiceError("category", name_or_index, categories)


__all__ = ["index_in"]
