# SPDX-License-Identifier: GPL-3.0-or-later
"""The memory check before a batch of takes: the estimate, the refusal and the warning."""

import pytest

from model_runtime import memory_budget as mb
from model_runtime.errors import S2AGInputError


def test_the_estimate_counts_takes_frames_and_channels():
    est = mb.estimate(60 * 60, 24, 32, 10, saving=False)
    assert est.keys == 32 * (60 * 60 * 24 + 1) * 10 * 4
    assert est.held == est.keys * mb.BYTES_PER_KEY == est.peak
    assert 8 < est.held / 2**30 < 9           # the hour of 32 takes that crashed: about 8 GB
    assert mb.estimate(60 * 60, 24, 32, 10, saving=True).peak == 2 * est.held


def test_a_batch_past_the_free_memory_is_refused_naming_what_to_lower():
    est = mb.estimate(60 * 60, 60, 32, 10, saving=True)
    with pytest.raises(S2AGInputError) as exc:
        mb.check(est, 3600, 60, 32, free=4 * 2**30)
    text = str(exc.value)
    assert "32 takes of 60:00.0 of speech at 60 fps need about 20.6 GB" in text
    assert "only 4.0 GB is free" in text and "fewer takes" in text and "frame rate" in text


def test_past_half_the_free_memory_a_warning_and_below_it_nothing():
    est = mb.estimate(600, 24, 8, 10, saving=True)     # 10 minutes: 0.34 GB, 0.69 saving
    warning = mb.check(est, 600, 24, 8, free=2**30)
    assert warning and "more than half of the 1.0 GB free" in warning
    assert "(0.7 GB while the .blend is saved)" in warning
    assert mb.check(est, 600, 24, 8, free=64 * 2**30) is None


def test_free_memory_reads_this_machine():
    free = mb.free_memory()
    assert free is None or free > 0
