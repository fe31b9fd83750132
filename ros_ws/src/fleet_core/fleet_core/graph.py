"""Communication graph of Section II and the stacked stabilising function (6).

Node 0 is the leader, followers are 1..N (index 0..N-1 in arrays).
``A[i, k] > 0`` iff follower i receives from follower k; ``b[i] > 0`` iff
follower i receives from the leader.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .errors import GraphError
from .kinds import Field

#: Jacobi sweeps stop being added once the iteration matrix power is below
#: this (infinity norm): the result then agrees with (H kron I3)^-1 to well
#: under 1e-10 for any alpha of sensible size.
JACOBI_CONTRACTION = 1e-15
MAX_JACOBI_SWEEPS = 10_000

#: The graph's fields, declared once: the scenario's ``graph:`` (checked here, in CommunicationGraph) and the
#: controller's parameters of its row of the graph (fleet_core.params.GRAPH_PARAMS). A weight a_ik or b_i is
#: >= 0 (0: no edge); a node's descriptor stops at 1e12.
WEIGHT = Field("weight", "edge weight (0: no edge)", 0.0, low=0.0, ros_range=(0.0, 1e12))
#: N, the number of followers (a node's descriptor stops at 100000)
FOLLOWERS = Field("followers", "number of followers N (enters Cbar1 through N/4)", 1.0, low=1.0, integer=True,
                  ros_range=(1.0, 100_000.0))
#: sweeps of the neighbour iteration per step (:meth:`CommunicationGraph.jacobi_sweeps`; 1 on acyclic graphs)
ALPHA_SWEEPS = Field("alpha_sweeps", "1 on acyclic graphs; else Jacobi sweeps of the neighbour iteration", 1.0,
                     low=1.0, high=float(MAX_JACOBI_SWEEPS), integer=True)


@dataclass(frozen=True)
class CommunicationGraph:
    """Adjacency ``A`` (N x N) and leader weights ``b`` (N) of Section II, validated."""

    A: NDArray[np.float64]
    b: NDArray[np.float64]
    names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=np.float64)
        b = np.asarray(self.b, dtype=np.float64)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
            raise GraphError(f"adjacency: must be a non-empty square matrix, got shape {A.shape}")
        n = A.shape[0]
        if b.shape != (n,):
            raise GraphError(f"leader_weights: expected {n} entries, got shape {b.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise GraphError("adjacency and leader_weights: entries must be finite")
        low = WEIGHT.low or 0.0
        if np.any(A < low) or np.any(b < low):
            raise GraphError(f"adjacency and leader_weights: entries must be non-negative ({WEIGHT.range_text()})")
        if np.any(np.diag(A) != 0):
            raise GraphError("adjacency: diagonal must be zero (a_ii = 0)")
        names = self.names or tuple(f"follower {i + 1}" for i in range(n))
        if len(names) != n:
            raise GraphError(f"names: expected {n}, got {len(names)}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "names", tuple(names))
        unreachable = self.unreachable()
        if unreachable:
            listed = ", ".join(names[i] for i in unreachable)
            raise GraphError(f"no path from the leader to: {listed}")
        # every follower reachable from the leader makes H a nonsingular M-matrix (Section II)

    # --- matrices of Section II ------------------------------------------------

    @property
    def N(self) -> int:
        return int(self.A.shape[0])

    @property
    def B(self) -> NDArray[np.float64]:
        return np.diag(self.b)

    @property
    def D(self) -> NDArray[np.float64]:
        """In-degree matrix diag(sum_k a_ik)."""
        return np.diag(self.A.sum(axis=1))

    @property
    def L(self) -> NDArray[np.float64]:
        """Laplacian L = D - A."""
        return self.D - self.A

    @property
    def H(self) -> NDArray[np.float64]:
        """H = B + D - A (eq. 18), a nonsingular M-matrix when every follower is reachable."""
        return self.B + self.L

    @property
    def h(self) -> NDArray[np.float64]:
        """h_i = b_i + sum_k a_ik (eq. 5)."""
        return np.asarray(self.b + self.A.sum(axis=1), dtype=np.float64)

    def in_neighbours(self, i: int) -> list[tuple[int, float]]:
        """[(k, a_ik)] for a_ik > 0, k ascending: whom follower i receives from."""
        return [(k, float(self.A[i, k])) for k in range(self.N) if self.A[i, k] > 0]

    def out_weight_squares(self, i: int) -> float:
        """sum_k a_ki^2 of Cbar2 (eq. 11): over followers that receive from i."""
        return float(sum(float(self.A[k, i]) ** 2 for k in range(self.N)))

    # --- structure -------------------------------------------------------------

    def unreachable(self) -> list[int]:
        """Followers with no directed path from the leader (indices)."""
        reached = {i for i in range(self.N) if self.b[i] > 0}
        frontier = list(reached)
        while frontier:
            k = frontier.pop()
            for i in range(self.N):
                if self.A[i, k] > 0 and i not in reached:
                    reached.add(i)
                    frontier.append(i)
        return [i for i in range(self.N) if i not in reached]

    def topological_order(self) -> list[int] | None:
        """Followers ordered so in-neighbours come first; None if the graph has a cycle."""
        indeg = [len(self.in_neighbours(i)) for i in range(self.N)]
        ready = [i for i in range(self.N) if indeg[i] == 0]
        order: list[int] = []
        while ready:
            ready.sort()
            k = ready.pop(0)
            order.append(k)
            for i in range(self.N):
                if self.A[i, k] > 0:
                    indeg[i] -= 1
                    if indeg[i] == 0:
                        ready.append(i)
        return order if len(order) == self.N else None

    @property
    def is_acyclic(self) -> bool:
        return self.topological_order() is not None

    def jacobi_sweeps(self) -> int:
        """Sweeps of the neighbour iteration, fixed from the graph alone.

        The iteration ``alpha^(s+1)_i = -(1/h_i)(Cbar1 e1_i - sum_k a_ik alpha^(s)_k)``
        from ``alpha^(0) = 0`` has error ``G^s alpha*`` with ``G = diag(h)^-1 A``.
        H is a nonsingular M-matrix, so rho(G) < 1 and the error vanishes. On an
        acyclic graph G is nilpotent and the count is the longest path (in
        nodes); otherwise it is the smallest s with ||G^s||_inf <= 1e-15, and
        at least 2 (a graph with a cycle always runs the iteration over topics).
        """
        G = self.A / self.h[:, None]
        P = np.eye(self.N)
        floor = 1 if self.is_acyclic else 2
        for s in range(1, MAX_JACOBI_SWEEPS + 1):
            P = P @ G
            norm = float(np.abs(P).sum(axis=1).max())
            if s >= floor and (norm == 0.0 or norm <= JACOBI_CONTRACTION):
                return s
        raise GraphError(  # pragma: no cover - needs rho(G) extremely close to 1
            f"the neighbour iteration needs more than {MAX_JACOBI_SWEEPS} sweeps")


def alpha_exact(graph: CommunicationGraph, cbar1_e1: Sequence[Sequence[float]]) -> NDArray[np.float64]:
    """Solve (H kron I3) alpha = -(stacked Cbar1 e1), eq. (6); returns shape (N, 3)."""
    rhs = -np.asarray(cbar1_e1, dtype=np.float64).reshape(graph.N * 3)
    return np.linalg.solve(np.kron(graph.H, np.eye(3)), rhs).reshape(graph.N, 3)
