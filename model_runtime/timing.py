# SPDX-License-Identifier: GPL-3.0-or-later
"""The model's clock, defined once: speech at 16 kHz, poses at 15 fps, and the reference's
windows of 34 frames whose first 4 are the seed, a new one every 30 frames (2 s).

A model's own window length is in its config (`n_poses`, `n_pre_poses`);
`synthesis.WindowGeometry` reads it from there.
"""

SAMPLE_RATE = 16000   # Hz: every speech input of the model
FPS = 15              # pose frames a second
N_POSES = 34          # frames in a window (the reference's n_poses)
N_SEED = 4            # of them, seed frames (n_pre_poses)
STRIDE_FRAMES = N_POSES - N_SEED   # 30: a new window every 2 s


def window_samples(n_poses: int = N_POSES) -> int:
    """Speech samples under one window: the reference truncates 34 / 15 * 16000 to 36266."""
    return int(n_poses / FPS * SAMPLE_RATE)


WINDOW_SAMPLES = window_samples()
