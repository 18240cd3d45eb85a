# SPDX-License-Identifier: GPL-3.0-or-later
"""The one exception type the runtime raises for bad input.

It subclasses ValueError so callers that only know the standard library can
still catch it; the message always names the problem and what to do.
"""


class S2AGInputError(ValueError):
    """Input (audio, text, weights, options) that the runtime cannot use."""
