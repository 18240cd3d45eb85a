# SPDX-License-Identifier: GPL-3.0-or-later
"""The latest batch of takes: which actions it holds and which one the rig plays.

The style sample slider switches among the takes of this batch only; older batches stay in
the file as ordinary actions.
"""

from __future__ import annotations

from . import keyframes


def batch_actions(settings) -> list:
    return [t.action for t in settings.takes if t.action is not None]


def record_batch(settings, obj, actions) -> None:
    settings.takes.clear()
    for action in actions:
        settings.takes.add().action = action
    settings.takes_object = obj


def show_sample(settings, index: int) -> bool:
    """Assign take `index` of the latest batch to its rig; False when there is none."""
    obj = settings.takes_object
    actions = batch_actions(settings)
    if obj is None or not actions:
        return False
    index = min(max(int(index), 0), len(actions) - 1)
    if obj.animation_data is None or obj.animation_data.action != actions[index]:
        keyframes.assign_take(obj, actions[index])
    return True
