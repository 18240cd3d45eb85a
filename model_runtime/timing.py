# SPDX-License-Identifier: GPL-3.0-or-later
"""The reference's clock: speech at 16 kHz, poses at 15 fps, windows of 34 frames whose
first 4 are the seed, a new one every 30 frames (2 s).

These are `ModelConfig`'s defaults, so a weights file written before its config held a
frame rate or a window loads with them. The runtime reads a model's own clock from its
config (`fps`, `n_poses`, `n_pre_poses`; `synthesis.WindowGeometry.of`), never from here.
"""

SAMPLE_RATE = 16000   # Hz: every speech input of the model
FPS = 15              # pose frames a second
N_POSES = 34          # frames in a window (the reference's n_poses)
N_SEED = 4            # of them, seed frames (n_pre_poses)
STRIDE_FRAMES = N_POSES - N_SEED   # 30: a new window every 2 s


def window_samples(n_poses: int = N_POSES, fps: float = FPS) -> int:
    """Speech samples under one window: the reference truncates 34 / 15 * 16000 to 36266."""
    return int(n_poses / fps * SAMPLE_RATE)


WINDOW_SAMPLES = window_samples()
