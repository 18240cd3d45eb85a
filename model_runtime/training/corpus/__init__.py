# SPDX-License-Identifier: GPL-3.0-or-later
"""A co-speech training corpus built from ../shared/data (see `build` and `compose`).

Nothing here is needed at inference time; the add-on never imports it.
"""
