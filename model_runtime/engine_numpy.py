# SPDX-License-Identifier: GPL-3.0-or-later
"""The S2AG generator in plain numpy (eval mode), for Blender's Python (the parity tests hold
a numpy discriminator too: tests/support.py).

Same maths and weights as `model_torch`; no torch needed. Weights are reshaped
once at load time (BatchNorm turned into scale/shift, weight norm resolved,
GRU gates pre-scaled) so that inference is a short chain of matrix products.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.lib.stride_tricks import as_strided, sliding_window_view

from .config import ModelConfig
from .graph import affective_graphs
from .skeleton import BODY_PARTS

F32 = np.float32
BN_EPS = 1e-5


def _f(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=F32)


def matmul(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """x (..., D) @ w (D, O) as one 2-D product.

    numpy only hands C-ordered 2-D operands to BLAS; a stacked or transposed x
    falls back to a loop that is 20x slower, so flatten (copying if needed) first.
    """
    return (x.reshape(-1, x.shape[-1]) @ w).reshape(x.shape[:-1] + (w.shape[1],))


def leaky_relu(x: np.ndarray, slope: float) -> np.ndarray:
    return np.maximum(x, x * F32(slope))   # for 0 <= slope <= 1: the same, in one pass less


# ------------------------------------------------------------------------- layer helpers


class BatchNorm:
    """Eval-mode BatchNorm as one multiply-add per channel (channel axis given)."""

    def __init__(self, t: dict, prefix: str):
        scale = t[f"{prefix}.weight"] / np.sqrt(t[f"{prefix}.running_var"] + F32(BN_EPS))
        self.scale = _f(scale)
        self.shift = _f(t[f"{prefix}.bias"] - t[f"{prefix}.running_mean"] * scale)

    def __call__(self, x: np.ndarray, axis: int = 1) -> np.ndarray:
        shape = [1] * x.ndim
        shape[axis] = -1
        return x * self.scale.reshape(shape) + self.shift.reshape(shape)


class Conv1d:
    """Conv1d (B, C, L) -> (B, O, L') as one matrix product over unfolded windows."""

    def __init__(self, weight, bias, padding=0, dilation=1, stride=1, causal=False):
        o, c, k = weight.shape
        self.k, self.padding, self.dilation, self.stride = k, padding, dilation, stride
        self.causal = causal  # pad only on the left (the reference pads both sides, then chops)
        # (C*K, O) with the window axis spaced by dilation
        self.w = _f(weight.transpose(1, 2, 0).reshape(c * k, o))
        self.b = _f(bias) if bias is not None else None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        p = self.padding
        x = np.pad(x, ((0, 0), (0, 0), (p, 0) if self.causal else (p, p)))
        span = (self.k - 1) * self.dilation + 1
        win = sliding_window_view(x, span, axis=2)[:, :, ::self.stride, ::self.dilation]
        b, c, length, k = win.shape
        y = win.transpose(0, 2, 1, 3).reshape(b * length, c * k) @ self.w
        if self.b is not None:
            y += self.b
        return y.reshape(b, length, -1).transpose(0, 2, 1)


def conv1d_from(t: dict, prefix: str, **kw) -> Conv1d:
    return Conv1d(t[f"{prefix}.weight"], t.get(f"{prefix}.bias"), **kw)


class Linear:
    def __init__(self, t: dict, prefix: str):
        self.w = _f(t[f"{prefix}.weight"].T)
        self.b = _f(t[f"{prefix}.bias"])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return matmul(x, self.w) + self.b


class GRU:
    """Multi-layer bidirectional GRU, batch first, zero initial state (PyTorch gate layout).

    Pre-scaling (by 0.5, exact in binary) makes each gate a single tanh with no
    overflow: sigmoid(a) = (1 + tanh(a / 2)) / 2. The r and z rows of both weight
    matrices are halved for that; the n rows of W_hh and b_hn are halved too, to
    absorb the factor 2 of (1 + tanh) in r * (W_hn h + b_hn).
    """

    def __init__(self, t: dict, prefix: str, layers: int, hidden: int):
        self.hidden = hidden
        self.layers = []
        half_rz = np.ones((3 * hidden, 1), F32)
        half_rz[:2 * hidden] = 0.5
        for layer in range(layers):
            dirs = []
            for sfx in ("", "_reverse"):
                w_ih = t[f"{prefix}.weight_ih_l{layer}{sfx}"] * half_rz
                b_ih = t[f"{prefix}.bias_ih_l{layer}{sfx}"] * half_rz[:, 0]
                w_hh = t[f"{prefix}.weight_hh_l{layer}{sfx}"] * F32(0.5)
                b_hh = t[f"{prefix}.bias_hh_l{layer}{sfx}"] * F32(0.5)
                # b_hr and b_hz add straight onto the input part; b_hn sits inside r * (...)
                b_in = b_ih.copy()
                b_in[:2 * hidden] += b_hh[:2 * hidden]
                dirs.append((w_ih.T, b_in, w_hh.T, b_hh[2 * hidden:]))
            # both directions' input projections in one product: (D, 6H); their recurrences
            # stacked (2, H, 3H) and (2, 1, H) so one call advances both
            w_in = _f(np.concatenate([dirs[0][0], dirs[1][0]], axis=1))
            b_in = _f(np.concatenate([dirs[0][1], dirs[1][1]]))
            # W_hh with b_hn as an extra row, met by a constant 1 after each state: (2, H+1, 3H)
            w_hh = np.zeros((2, hidden + 1, 3 * hidden), F32)
            for d, (_, _, w, b_hn) in enumerate(dirs):
                w_hh[d, :hidden], w_hh[d, hidden, 2 * hidden:] = w, b_hn
            self.layers.append((w_in, b_in, w_hh))
        self._products = {}   # (layer, batch) -> the step product chosen for it

    def input_weights(self, layer: int = 0) -> tuple[np.ndarray, np.ndarray]:
        return self.layers[layer][0], self.layers[layer][1]

    def __call__(self, x: np.ndarray | None, first_projection: np.ndarray | None = None):
        """x (B, T, D) -> (B, T, 2H). `first_projection` replaces layer 0's x @ W + b."""
        for i, (w_in, b_in, w_hh) in enumerate(self.layers):
            proj = first_projection if (i == 0 and first_projection is not None) else \
                matmul(x, w_in) + b_in
            x = self._run(proj, w_hh, self._step_product(i, w_hh, proj.shape[0]))
        return x

    def _step_product(self, layer: int, w_hh: np.ndarray, batch: int):
        """state (2, B, H+1) @ W_hh (2, H+1, 3H) -> gh, as one stacked product or as one
        product per gate. Past a few hundred columns OpenBLAS can leave its small-matrix path
        (the paper's 900 columns at 8 samples ran 2x slower than three 300-column products
        on one CPU, and 30 % faster on another): each (layer, batch) is timed once, both
        ways, and split only where that is faster and gives exactly the same numbers."""
        key = (layer, batch)
        if key not in self._products:
            hid = self.hidden
            gates = [(np.ascontiguousarray(w_hh[..., g * hid:(g + 1) * hid]),
                      slice(g * hid, (g + 1) * hid)) for g in range(3)]

            def stacked(state, out):
                np.matmul(state, w_hh, out=out)

            def per_gate(state, out):
                for w, cols in gates:
                    np.matmul(state, w, out=out[..., cols])

            self._products[key] = _faster_if_same(stacked, per_gate, (2, batch, hid + 1),
                                                  (2, batch, 3 * hid))
        return self._products[key]

    def _run(self, proj, w_hh, product):
        """Both directions at once: step s advances the forward pass at frame s and the
        backward pass at frame T-1-s. Time-major, so each step is one stacked
        (2, B, H+1) @ (2, H+1, 3H) product (the layout OpenBLAS runs fastest for a few
        samples: 30 % faster than W @ h here) and every slice is contiguous."""
        b, steps, _ = proj.shape
        hid = self.hidden
        p = proj.reshape(b, steps, 2, 3 * hid)
        p = np.stack([p[:, :, 0], p[:, ::-1, 1]], axis=2)          # backward in its own order
        p = p.transpose(1, 2, 0, 3)                                # (T, 2, B, 3H)
        p_rz, p_n = np.ascontiguousarray(p[..., :2 * hid]), np.ascontiguousarray(p[..., 2 * hid:])
        states = np.empty((steps + 1, 2, b, hid + 1), F32)       # row 0: the zero state
        states[0] = 0.0
        states[..., hid] = 1.0                                    # meets W_hh's b_hn row
        h_of = states[..., :hid]
        gh = np.empty((2, b, 3 * hid), F32)
        gh_rz, gh_n = gh[..., :2 * hid], gh[..., 2 * hid:]
        rz = np.empty((2, b, 2 * hid), F32)
        r, z = rz[..., :hid], rz[..., hid:]
        n = np.empty((2, b, hid), F32)
        # In place, into preallocated buffers: at these sizes numpy's per-call overhead is
        # most of a step, and allocation is most of that.
        for s in range(steps):
            h, new = h_of[s], h_of[s + 1]
            product(states[s], gh)
            np.add(p_rz[s], gh_rz, out=rz)
            np.tanh(rz, out=rz)
            rz += 1.0                                   # 2 * sigmoid for r and z
            np.multiply(gh_n, r, out=n)
            n += p_n[s]
            np.tanh(n, out=n)
            np.subtract(h, n, out=new)                  # (1 - z) n + z h = n + (h - n) z
            new *= z
            new *= 0.5
            new += n
        out = h_of[1:]
        fwd = out[:, 0].transpose(1, 0, 2)
        bwd = out[::-1, 1].transpose(1, 0, 2)
        return np.concatenate([fwd, bwd], axis=2)


def _faster_if_same(first, second, in_shape, out_shape, rounds: int = 12):
    """`second` where it gives first's numbers exactly and runs faster here, else `first`."""
    state = np.random.default_rng(0).standard_normal(in_shape).astype(F32)
    a, b = np.empty(out_shape, F32), np.empty(out_shape, F32)
    first(state, a)
    second(state, b)
    if not np.array_equal(a, b):
        return first
    best = {}
    for f, out in ((first, a), (second, b)):
        f(state, out)                                      # warm
        t0 = time.perf_counter()
        for _ in range(rounds):
            f(state, out)
        best[f] = time.perf_counter() - t0
    return second if best[second] < 0.9 * best[first] else first


# ------------------------------------------------------------------------- encoders


class TextEncoder:
    def __init__(self, t: dict, cfg: ModelConfig):
        self.embedding = _f(t["text_encoder.embedding.weight"])
        self.blocks = []
        for i in range(cfg.text_levels):
            base = f"text_encoder.tcn.network.{i}"
            d = 2 ** i
            pad = (cfg.text_kernel - 1) * d
            convs = []
            for name in ("conv1", "conv2"):
                v = t[f"{base}.{name}.weight_v"]
                g = t[f"{base}.{name}.weight_g"]
                w = g * v / np.sqrt((v.astype(np.float64) ** 2).sum(axis=(1, 2), keepdims=True))
                convs.append(Conv1d(w, t[f"{base}.{name}.bias"], padding=pad, dilation=d,
                                    causal=True))
            down = conv1d_from(t, f"{base}.downsample") if f"{base}.downsample.weight" in t \
                else None
            self.blocks.append((convs, down))
        self.decoder = Linear(t, "text_encoder.decoder")

    def __call__(self, words: np.ndarray) -> np.ndarray:  # (N, T) -> (N, T, 32)
        x = self.embedding[words].transpose(0, 2, 1)
        for (c1, c2), down in self.blocks:
            h = np.maximum(c2(np.maximum(c1(x), 0)), 0)
            x = np.maximum(h + (x if down is None else down(x)), 0)
        return self.decoder(x.transpose(0, 2, 1))


class MFCCEncoder:
    def __init__(self, t: dict, cfg: ModelConfig):
        self.layers = []
        for i in range(1, 5):
            k = t[f"audio_encoder.conv{i}.weight"].shape[2]
            self.layers.append((conv1d_from(t, f"audio_encoder.conv{i}", padding=k // 2),
                                BatchNorm(t, f"audio_encoder.batch_norm{i}")))
        self.linear = Linear(t, "audio_encoder.linear1")

    def __call__(self, mfcc: np.ndarray) -> np.ndarray:  # (N, 37, 71) -> (N, 34, 32)
        x = mfcc.transpose(0, 2, 1)
        for conv, bn in self.layers:
            x = leaky_relu(bn(conv(x)), 0.3)
        return leaky_relu(self.linear(x), 0.3)


class WavEncoder:
    """GTC's raw-waveform encoder (the "w/o MFCC" ablation)."""

    def __init__(self, t: dict, cfg: ModelConfig):
        p = "audio_encoder.feat_extractor"
        self.convs = [conv1d_from(t, f"{p}.0", padding=1600, stride=5),
                      conv1d_from(t, f"{p}.3", stride=6), conv1d_from(t, f"{p}.6", stride=6),
                      conv1d_from(t, f"{p}.9", stride=6)]
        self.bns = [BatchNorm(t, f"{p}.{i}") for i in (1, 4, 7)]

    def __call__(self, wav: np.ndarray) -> np.ndarray:  # (N, samples) -> (N, 34, 32)
        x = wav[:, None, :].astype(F32)
        for conv, bn in zip(self.convs[:3], self.bns):
            x = leaky_relu(bn(conv(x)), 0.3)
        return self.convs[3](x).transpose(0, 2, 1)


class TimeConv:
    """A convolution over the time axis of (B, T, F) frames, zero padded (odd kernel k,
    centred): each output frame is the k frames around it, flattened, times one (F * k, O)
    matrix. Any mixing across the feature axis (graph nodes, channels) sits in that matrix."""

    def __init__(self, taps: np.ndarray, bias: np.ndarray):  # taps (k, F, O)
        k, f, o = taps.shape
        assert k % 2 == 1, "centred time kernels only"
        self.k, self.pad = k, k // 2
        self.w = _f(taps.reshape(k * f, o))                       # row tap * F + f
        self.b = _f(bias)

    def __call__(self, x: np.ndarray, n_out: int | None = None) -> np.ndarray:
        """(B, T, F) -> (B, n_out, O): the first n_out output frames (default all T)."""
        b, steps, f = x.shape
        n_out = steps if n_out is None else n_out
        if not 0 < n_out <= steps:   # the strided unfold below must stay inside each sample
            raise ValueError(f"TimeConv: {n_out} output frames asked from {steps}")
        if self.k > 1:
            # Zero-padded frames in one buffer: output frame t reads the k * F numbers from
            # padded frame t on, one contiguous run, so the unfold below is one plain copy.
            padded = np.zeros((b, steps + 2 * self.pad, f), F32)
            padded[:, self.pad:self.pad + steps] = x
            st = padded.strides
            x = as_strided(padded, (b, n_out, self.k * f), (st[0], st[1], st[2]),
                           writeable=False)
        # contiguous first: at batch 1 the reshape of the overlapping unfold is still a
        # view, which numpy multiplies without BLAS (16x slower)
        y = np.ascontiguousarray(x[:, :n_out]).reshape(b * n_out, -1) @ self.w
        y += self.b
        return y.reshape(b, n_out, -1)


def _folded(taps: np.ndarray, bias: np.ndarray, bn: BatchNorm, nodes: int = 1) -> TimeConv:
    """TimeConv followed by an eval-mode BatchNorm over its channels (repeated per node)."""
    scale, shift = np.tile(bn.scale, nodes), np.tile(bn.shift, nodes)
    return TimeConv(taps * scale, bias * scale + shift)


class STGraphConv:
    """One spatial-temporal graph block on (B, T, V * C) frames, node-major (feature v * C + c).

    The reference's graph convolution (a temporal conv to K * C channels, then node mixing by
    each adjacency slice, summed over slices), its BatchNorm, its (time, node index) conv and
    its 1x1 residual are each one dense matrix here: the graph, the node kernel's zero padding
    and the BatchNorms are folded into the weights at load time. Two products and a residual.
    """

    def __init__(self, t: dict, prefix: str, adjacency: np.ndarray):
        a = adjacency.astype(np.float64)                      # (K, V, V)
        n_slices, nodes, _ = a.shape
        w = t[f"{prefix}.gcn.conv.weight"][..., 0].astype(np.float64)   # (K * C, C_in, kt)
        c = w.shape[0] // n_slices
        w = w.reshape(n_slices, c, w.shape[1], w.shape[2])
        # input (tap, node v, channel i) -> output (node u, channel c): sum_k w[k, c, i] A[k, v, u]
        taps = np.einsum("kcit,kvu->tviuc", w, a).reshape(w.shape[3], -1, nodes * c)
        bias = np.einsum("kc,kvu->uc", t[f"{prefix}.gcn.conv.bias"].reshape(n_slices, c), a)
        self.spatial = _folded(taps, bias.reshape(-1), BatchNorm(t, f"{prefix}.tcn.0"), nodes)

        w2 = t[f"{prefix}.tcn.2.weight"].astype(np.float64)   # (O, C, kt, kv)
        out, _, kt, kv = w2.shape
        dense = np.zeros((kt, nodes, c, nodes, out))          # (tap, node in, c, node out, o)
        for j in range(kv):                                   # node offset j - kv // 2
            for u in range(nodes):
                v = u + j - kv // 2
                if 0 <= v < nodes:
                    dense[:, v, :, u, :] = w2[:, :, :, j].transpose(2, 1, 0)
        self.temporal = _folded(dense.reshape(kt, nodes * c, nodes * out),
                                np.tile(t[f"{prefix}.tcn.2.bias"], nodes),
                                BatchNorm(t, f"{prefix}.tcn.3"), nodes)

        r = t[f"{prefix}.residual.0.weight"][:, :, 0, 0].T.astype(np.float64)  # (C_in, O)
        self.residual = _folded(np.kron(np.eye(nodes), r)[None],
                                np.tile(t[f"{prefix}.residual.0.bias"], nodes),
                                BatchNorm(t, f"{prefix}.residual.1"), nodes)
        self.radius = self.spatial.pad + self.temporal.pad   # frames read on either side

    def __call__(self, x: np.ndarray, n_out: int | None = None) -> np.ndarray:
        """(B, T, V * C_in) -> (B, n_out, V * C): the first n_out frames (default all T)."""
        n_out = x.shape[1] if n_out is None else n_out
        h = np.maximum(self.spatial(x, min(x.shape[1], n_out + self.temporal.pad)), 0)
        return leaky_relu(self.temporal(h, n_out) + self.residual(x[:, :n_out]), 0.01)


class AffectiveEncoder:
    """(B, T, 27) bone directions -> (B, T, 8): bones graph, body parts graph, two 1-D convs.

    Frames stay time-major, (B, T, features), from input to output: no transposes between
    stages. The reference's channel orders (BatchNorm1d over c * 9 + bone, parts gathered as
    channel c * 3 + bone-in-part) become index maps into this layout, applied at load time.
    """

    def __init__(self, t: dict, prefix: str = "aff_encoder"):
        a1, a2 = affective_graphs()
        self.st_gcn1 = STGraphConv(t, f"{prefix}.st_gcn1", a1)
        self.st_gcn2 = STGraphConv(t, f"{prefix}.st_gcn2", a2)
        c = self.st_gcn1.spatial.w.shape[1] // 9
        bones = np.arange(9)
        # to parts: output feature p * 3C + c * 3 + j is bone BODY_PARTS[p][j], channel c
        parts = np.array(BODY_PARTS)                                        # (3, 3) bones
        self.gather = (parts[:, None, :] * c + np.arange(c)[None, :, None]).reshape(-1)
        bn1 = BatchNorm(t, f"{prefix}.batch_norm1")                         # channel c * 9 + bone
        order1 = (np.arange(c)[None, :] * 9 + bones[:, None]).reshape(-1)   # at bone * C + c
        self.bn1_scale = bn1.scale[order1][self.gather]
        self.bn1_shift = bn1.shift[order1][self.gather]
        bn2 = BatchNorm(t, f"{prefix}.batch_norm2")                         # channel c * 3 + part
        order2 = (np.arange(c)[None, :] * 3 + np.arange(3)[:, None]).reshape(-1)
        self.bn2_scale, self.bn2_shift = bn2.scale[order2], bn2.shift[order2]
        w3 = t[f"{prefix}.conv3.weight"][:, order2]                         # (O, part * C + c, k)
        self.conv3 = _folded(w3.transpose(2, 1, 0), t[f"{prefix}.conv3.bias"],
                             BatchNorm(t, f"{prefix}.batch_norm3"))
        self.conv4 = _folded(t[f"{prefix}.conv4.weight"].transpose(2, 1, 0),
                             t[f"{prefix}.conv4.bias"], BatchNorm(t, f"{prefix}.batch_norm4"))
        # The stages, each with how many frames on either side one output frame reads.
        self.stages = ((self.st_gcn1, self.st_gcn1.radius), (self._to_parts, 0),
                       (self.st_gcn2, self.st_gcn2.radius), (self._convs3, self.conv3.pad),
                       (self._convs4, self.conv4.pad))
        self._zero_cache = {}   # (T, F) -> every stage's output for an all-zero input

    # Each stage maps (B, T, F) to its first n_out frames (default all T).
    def _to_parts(self, x, n_out=None):    # (B, T, 9 * C) -> BatchNorm1d, gathered: 3 * 3C
        return x[:, :n_out, self.gather] * self.bn1_scale + self.bn1_shift

    def _convs3(self, x, n_out=None):      # 3 * C -> C
        return leaky_relu(self.conv3(x * self.bn2_scale + self.bn2_shift, n_out), 0.01)

    def _convs4(self, x, n_out=None):      # C -> 8
        return leaky_relu(self.conv4(x, n_out), 0.01)

    def __call__(self, dir_vec: np.ndarray) -> np.ndarray:  # (B, T, 27) -> (B, T, 8)
        x = _f(dir_vec)
        steps = x.shape[1]
        moving = np.flatnonzero(np.any(x != 0, axis=(0, 2)))
        last = moving[-1] if len(moving) else -1
        if last + sum(r for _, r in self.stages) >= steps - 1:
            for stage, _ in self.stages:
                x = stage(x)
            return x
        return self._from_seed(x, last)

    def _from_seed(self, x, last: int):
        """The decoder's input is a few seed frames followed by zeros. An output frame reads
        only `radius` frames either side per stage, so frames beyond the seed's reach are the
        same as for an all-zero input: those come from a cached zero run, and each stage
        computes only the frames the seed reaches, from those plus its radius. The same
        numbers up to float32 rounding (BLAS blocks shorter products differently: < 1e-5),
        half the work."""
        b, steps, _ = x.shape
        cone = last
        for (stage, r), cached in zip(self.stages, self._zero_run(steps, x.shape[2])):
            cone += r
            part = stage(x[:, :min(steps, cone + r + 1)], cone + 1)
            x = np.repeat(cached, b, axis=0)
            x[:, :cone + 1] = part
        return x

    def _zero_run(self, steps: int, features: int) -> list:
        key = (steps, features)
        if key not in self._zero_cache:
            x, outs = np.zeros((1, steps, features), F32), []
            for stage, _ in self.stages:
                x = stage(x)
                outs.append(x)
            self._zero_cache[key] = outs
        return self._zero_cache[key]


# ------------------------------------------------------------------------- networks


class NumpyGenerator:
    """Eval-mode PoseGenerator. Same call pattern as `model_torch.PoseGenerator`."""

    def __init__(self, cfg: ModelConfig, tensors: dict):
        t = {k: np.asarray(v) for k, v in tensors.items()}
        self.cfg = cfg
        self.audio_encoder = WavEncoder(t, cfg) if cfg.hears_waveform else \
            MFCCEncoder(t, cfg)
        self.text_encoder = TextEncoder(t, cfg)
        self.aff_encoder = AffectiveEncoder(t) if cfg.has_affective_encoder else None
        self.speaker_table = _f(t["speaker_embedding.0.weight"])
        self.speaker_linear = Linear(t, "speaker_embedding.1")
        self.speaker_mu_linear = Linear(t, "speaker_mu")
        self.speaker_log_var_linear = Linear(t, "speaker_log_var")
        self.gru = GRU(t, "gru", cfg.gru_layers, cfg.gru_hidden)
        self.out0 = Linear(t, "out.0")
        self.out2 = Linear(t, "out.2")
        # layer-0 input weights split by source: pose | speech (audio + text) | z
        w, self.gru_b0 = self.gru.input_weights(0)
        p, s = cfg.pose_feat, cfg.audio_feat + cfg.text_feat
        self.w_pose, self.w_speech, self.w_z = _f(w[:p]), _f(w[p:p + s]), _f(w[p + s:])

    def encode_speech(self, words: np.ndarray, audio: np.ndarray) -> np.ndarray:
        """(N, 34) word ids, (N, 37, 71) MFCC or (N, samples) wave -> (N, 34, 64)."""
        return np.concatenate([self.audio_encoder(_f(audio)), self.text_encoder(words)], axis=2)

    def project_speech(self, speech: np.ndarray) -> np.ndarray:
        """The speech part of the GRU's first input projection, for many windows at once."""
        return matmul(speech, self.w_speech)

    def speaker_style(self, vid_indices) -> tuple[np.ndarray, np.ndarray]:
        s = self.speaker_linear(self.speaker_table[np.asarray(vid_indices)])
        return self.speaker_mu_linear(s), self.speaker_log_var_linear(s)

    def decode(self, pre_seq: np.ndarray, speech_projection: np.ndarray, z: np.ndarray):
        """pre_seq (B, 34, 28), speech_projection (B or 1, 34, 6H), z (B, 16) -> (B, 34, 27)."""
        pre_seq = _f(pre_seq)
        pose = pre_seq if self.aff_encoder is None else \
            self.aff_encoder(pre_seq[..., :self.cfg.pose_dim])
        proj = (matmul(pose, self.w_pose) + speech_projection
                + (_f(z) @ self.w_z + self.gru_b0)[:, None])
        h = self.gru(None, first_projection=proj)
        hid = self.cfg.gru_hidden
        h = h[..., :hid] + h[..., hid:]
        return self.out2(leaky_relu(self.out0(h), 0.01))

    def forward(self, pre_seq, in_text, in_audio, vid_indices, eps):
        """The reference forward with the noise given: (dir_vec, z, z_mu, z_log_var)."""
        mu, log_var = self.speaker_style(vid_indices)
        z = mu + _f(eps) * np.exp(F32(0.5) * log_var)
        speech = self.project_speech(self.encode_speech(np.asarray(in_text), in_audio))
        return self.decode(pre_seq, speech, z), z, mu, log_var
