# SPDX-License-Identifier: GPL-3.0-or-later
"""The one exception type the runtime raises for bad input.

It subclasses ValueError so callers that only know the standard library can
still catch it; the message always names the problem and what to do.
"""


class S2AGInputError(ValueError):
    """Input (audio, text, weights, options) that the runtime cannot use."""


def listed(items, n: int) -> str:
    """The first n items for a message, and how many more there are."""
    items = list(items)
    return ", ".join(map(str, items[:n])) + (f" and {len(items) - n} more"
                                             if len(items) > n else "")
