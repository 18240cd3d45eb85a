# SPDX-License-Identifier: GPL-3.0-or-later
"""Held-out evaluation of S2AG models, as the reference evaluates them, plus two baselines.

    data            the corpus windows of one split (manifest.json + npz shards)
    metrics         MAJE, MAD (GTC / S2AG evaluate_testset), beat consistency (BEAT),
                    style diversity
    speech_onsets   speech onsets as BEAT detects them (librosa's recipe in numpy)
    fgd             GTC's pose autoencoder (EmbeddingNet, 'pose' mode), its training, the
                    Frechet distance of its 32-d features
    baselines       mean pose; nearest-neighbour retrieval on speech features
    generation      model outputs through the runtime engines, batched over windows
    report          the table as text, JSON and Markdown; the beat plot (PNG)
    evaluate        the command line: python -m model_runtime.training.evaluation.evaluate

Needs torch (the FGD network) and matplotlib (the plot); never bpy.
"""
