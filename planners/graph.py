"""What the roadmap's graphs share: vertices with 3-D positions, undirected edges, their counts and the
weighted adjacency matrix. SPARS's dense graph, the roadmap and the SSP's mission graph are each one of
these (the mission graph keeps its own edge lengths; the others measure theirs)."""
from __future__ import annotations

import numpy as np


class UndirectedGraph:
    """Mix-in for a record with `positions` [V, 3] and undirected `edges` [E, 2] (and `lengths` [E])."""

    @property
    def n_vertices(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.edges.shape[0])

    def csr(self):
        """The symmetric V x V adjacency matrix weighted by the edges' lengths (scipy CSR)."""
        from scipy.sparse import csr_matrix

        e, w = self.edges, self.lengths
        rows, cols = np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])
        return csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(self.n_vertices, self.n_vertices))


class GeometricGraph(UndirectedGraph):
    """An `UndirectedGraph` whose edge lengths are the straight-line distances between their ends."""

    @property
    def lengths(self) -> np.ndarray:
        p = self.positions
        return np.linalg.norm(p[self.edges[:, 0]] - p[self.edges[:, 1]], axis=1)
