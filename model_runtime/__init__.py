# SPDX-License-Identifier: GPL-3.0-or-later
"""Speech-to-gesture runtime for S2AG. Never imports bpy.

Numpy is the only hard dependency; torch is used when importable.
"""

from .errors import S2AGInputError

__all__ = ["S2AGInputError"]
