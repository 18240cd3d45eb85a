# SPDX-License-Identifier: GPL-3.0-or-later
"""The one exception type the runtime raises for bad input.

It subclasses ValueError so callers that only know the standard library can
still catch it; the message always names the problem and what to do.
"""

import traceback


class S2AGInputError(ValueError):
    """Input (audio, text, weights, options) that the runtime cannot use."""


def listed(items, n: int) -> str:
    """The first n items for a message, and how many more there are."""
    items = list(items)
    return ", ".join(map(str, items[:n])) + (f" and {len(items) - n} more"
                                             if len(items) > n else "")


def failure_message(exc: BaseException, bug: str = "{}", expected: tuple = ()) -> str:
    """What to tell the user about a failure: bad input (S2AGInputError, or one of the
    `expected` types) says what to fix in its own message; anything else is a bug, so its
    traceback goes to stderr and the message is `bug` around its type and text."""
    if isinstance(exc, (S2AGInputError, *expected)):
        return str(exc)
    traceback.print_exception(type(exc), exc, exc.__traceback__)
    return bug.format(f"{type(exc).__name__}: {exc}")
