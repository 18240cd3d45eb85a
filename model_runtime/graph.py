# SPDX-License-Identifier: GPL-3.0-or-later
"""Adjacency tensors of the affective encoder's two graphs (ST-GCN "spatial" partitioning).

Graph 1 has the 9 bones as nodes, graph 2 the 3 body parts. Each is split into
5 slices: self links, then for hop 1 and hop 2 the "closer or level" and the
"further from the centre node" neighbours, each column-normalised.
"""

from __future__ import annotations

import numpy as np

from .skeleton import BODY_PART_EDGES, BONE_GRAPH_EDGES


def hop_distances(num_nodes: int, edges, max_hop: int) -> np.ndarray:
    """Hop distance between nodes; np.inf beyond max_hop (inf compares equal to itself)."""
    adj = np.eye(num_nodes, dtype=bool)
    for i, j in edges:
        adj[i, j] = adj[j, i] = True
    dist = np.full((num_nodes, num_nodes), np.inf)
    reach = np.eye(num_nodes, dtype=bool)
    step = np.eye(num_nodes, dtype=bool)
    dist[reach] = 0
    for hop in range(1, max_hop + 1):
        step = (step.astype(int) @ adj.astype(int)) > 0
        dist[step & ~reach] = hop
        reach |= step
    return dist


def spatial_adjacency(num_nodes: int, edges, center: int = 0, max_hop: int = 2) -> np.ndarray:
    """(2 * max_hop + 1, N, N) float64; A[k, v, w] weighs input node v for output node w."""
    dist = hop_distances(num_nodes, edges, max_hop)
    within = (dist <= max_hop).astype(np.float64)
    normalized = within / within.sum(axis=0, keepdims=True)  # divide by column degree
    to_center = dist[:, center]
    slices = [np.where(dist == 0, normalized, 0.0)]
    for hop in range(1, max_hop + 1):
        at_hop = dist == hop
        # the reference compares the row node's distance with the column node's
        closer = to_center[:, None] >= to_center[None, :]
        slices.append(np.where(at_hop & closer, normalized, 0.0))
        slices.append(np.where(at_hop & ~closer, normalized, 0.0))
    return np.stack(slices)


def affective_graphs() -> tuple[np.ndarray, np.ndarray]:
    """A1 (5, 9, 9) over bones and A2 (5, 3, 3) over body parts, float32 as the model uses them."""
    a1 = spatial_adjacency(9, BONE_GRAPH_EDGES)
    a2 = spatial_adjacency(3, BODY_PART_EDGES)
    return a1.astype(np.float32), a2.astype(np.float32)
