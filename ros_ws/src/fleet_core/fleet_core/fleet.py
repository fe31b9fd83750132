"""Fleet generators: the ``fleet:`` section of a scenario file.

A ``fleet:`` section stands for ``followers:`` and ``graph:``. It names a
follower count N, a graph kind, which followers the leader reaches and one
follower template, optionally with a seeded spread of any of the template's
numbers; :func:`expand_fleet` turns it into the plain document that runs
(``scripts/simulate.py --expand`` prints it). Followers are numbered 1..N
(``vessel_1`` .. ``vessel_N``); ``A[i, k] > 0`` means follower i + 1 receives
from follower k + 1 (0-based array indices), as in :mod:`fleet_core.graph`.

Graph kinds (``w`` = ``graph.weight``, every edge gets it):

* ``line``: 1 -> 2 -> ... -> N;
* ``ring``: the line plus N -> 1 (a cycle);
* ``star``: 1 -> k for every k > 1;
* ``tree``: complete tree with ``branching`` b, parent of follower k is
  ``(k - 2) // b + 1``;
* ``random``: each ordered pair k -> i (i != k) independently with
  probability ``p``, drawn with ``numpy.random.default_rng(seed)``;
* ``k_nearest``: follower i receives from the ``k`` followers nearest to it by
  initial position (x, y) (ties: lower number first).

``symmetric: true`` adds the reverse of every edge. The leader reaches
``leader.reaches``: ``root`` (follower 1, the default), ``all``, or a list of
follower numbers, with weight ``leader.weight`` (default 1).

Spread: ``spread: {seed: S, <path>: a | {relative: r}}`` with ``<path>`` a
number or list of numbers in the template (``theta``, ``initial.eta``,
``gains.C1``, ``gains.gamma`` ...): follower by follower, in order, then path
by path in the order written, each entry becomes ``x + U(-a, a)`` (``a`` a
number or one per entry) or ``x (1 + U(-r, r))``; ``M`` (a matrix) takes only
``relative`` and is scaled as a whole by one factor (it stays symmetric
positive definite). Everything drawn comes from one
``numpy.random.default_rng(seed)``, so a seed fixes the whole fleet.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

GRAPH_KINDS = ("line", "ring", "star", "tree", "random", "k_nearest")
#: The largest fleet a ``fleet:`` section may generate.
MAX_COUNT = 10_000
#: Template fields (a follower without its name).
TEMPLATE_KEYS = ("M", "coriolis", "damping", "theta", "initial", "gains")
TEMPLATE_OPTIONAL = ("quantizer", "disturbance")

_GRAPH_PARAMS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # kind: (required, optional) besides kind, weight, symmetric
    "line": ((), ()), "ring": ((), ()), "star": ((), ()),
    "tree": (("branching",), ()), "random": (("p", "seed"), ()), "k_nearest": (("k",), ()),
}


class Checker(Protocol):
    """What the expansion needs of the scenario loader's problem collector."""

    def fail(self, path: str, reason: str) -> None: ...

    def mapping(self, value: Any, path: str, required: Sequence[str],
                optional: Sequence[str] = ()) -> dict[str, Any] | None: ...

    def number(self, value: Any, path: str, *, positive: bool = False,
               unit_interval: bool = False) -> float | None: ...

    def choice(self, value: Any, path: str, options: Sequence[str]) -> str | None: ...


# --- graphs (pure functions) -------------------------------------------------------


def graph_edges(kind: str, n: int, *, branching: int = 2, p: float = 0.0, seed: int = 0, k: int = 1,
                positions: NDArray[np.float64] | None = None) -> list[tuple[int, int]]:
    """Directed edges (k, i), 0-based: follower i receives from follower k.

    Raises:
        ValueError: an unknown kind or a parameter out of range (named).
    """
    if n < 1:
        raise ValueError(f"count: must be >= 1, got {n}")
    if kind == "line":
        return [(i - 1, i) for i in range(1, n)]
    if kind == "ring":
        return [(i - 1, i) for i in range(1, n)] + ([(n - 1, 0)] if n > 2 else [])
    if kind == "star":
        return [(0, i) for i in range(1, n)]
    if kind == "tree":
        if branching < 1:
            raise ValueError(f"branching: must be >= 1, got {branching}")
        return [((i - 1) // branching, i) for i in range(1, n)]
    if kind == "random":
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p: must lie in [0, 1], got {p}")
        draws = np.random.default_rng(seed).random((n, n))
        return [(src, dst) for dst in range(n) for src in range(n) if src != dst and draws[dst, src] < p]
    if kind == "k_nearest":
        if not 1 <= k <= max(1, n - 1):
            raise ValueError(f"k: must lie in 1..{max(1, n - 1)} (count - 1), got {k}")
        if positions is None or positions.shape != (n, 2):
            raise ValueError(f"positions: expected shape ({n}, 2)")
        edges: list[tuple[int, int]] = []
        for dst in range(n):
            dist = np.hypot(positions[:, 0] - positions[dst, 0], positions[:, 1] - positions[dst, 1])
            order = sorted((float(dist[j]), j) for j in range(n) if j != dst)
            edges.extend((j, dst) for _, j in order[:k])
        return edges
    raise ValueError(f"kind: unknown {kind!r}, expected one of: {', '.join(GRAPH_KINDS)}")


def adjacency(n: int, edges: Sequence[tuple[int, int]], weight: float = 1.0,
              symmetric: bool = False) -> NDArray[np.float64]:
    """A (n x n) with ``A[i, k] = weight`` for every edge (k, i) (and (i, k) if symmetric)."""
    A = np.zeros((n, n), dtype=np.float64)
    for src, dst in edges:
        A[dst, src] = weight
        if symmetric:
            A[src, dst] = weight
    return A


# --- the fleet section --------------------------------------------------------------


def _int(ck: Checker, value: Any, path: str, low: int, high: int) -> int | None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        ck.fail(path, f"must be an integer in {low}..{high}, got {value!r}")
        return None
    return value


def _leaf(doc: Any, dotted: str) -> tuple[Any, bool]:
    node = doc
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None, False
        node = node[part]
    return node, True


def _set_leaf(doc: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = doc
    for part in parts[:-1]:
        node = node[part]
    node[parts[-1]] = value


def _spread_rules(ck: Checker, value: Any, template: Mapping[str, Any]
                  ) -> tuple[int, list[tuple[str, str, list[float], Any]]] | None:
    """(seed, [(path, mode, amplitudes, template value)]) with mode 'absolute' or 'relative'."""
    if not isinstance(value, Mapping):
        ck.fail("fleet.spread", "expected a mapping {seed: S, <template path>: amplitude}")
        return None
    seed = _int(ck, value.get("seed"), "fleet.spread.seed", 0, 2**63 - 1) if "seed" in value else None
    if "seed" not in value:
        ck.fail("fleet.spread.seed", "missing (a spread must be seeded to be reproducible)")
    rules: list[tuple[str, str, list[float], Any]] = []
    ok = seed is not None
    for key, amp in value.items():
        if key == "seed":
            continue
        path = f"fleet.spread.{key}"
        base, found = _leaf(template, str(key))
        if not found:
            ck.fail(path, "no such field in fleet.template (e.g. theta, initial.eta, gains.C1)")
            ok = False
            continue
        is_matrix = isinstance(base, list) and bool(base) and all(isinstance(r, list) for r in base)
        is_vector = isinstance(base, list) and not is_matrix
        if not is_matrix and not is_vector and (isinstance(base, (Mapping, bool)) or base is None):
            ck.fail(path, "spread applies to a number or a list of numbers only")
            ok = False
            continue
        size = len(base) if is_vector else 1
        if isinstance(amp, Mapping):
            if ck.mapping(amp, path, ("relative",)) is None or "relative" not in amp:
                ok = False
                continue
            mode, raw = "relative", amp["relative"]
        elif is_matrix:
            ck.fail(path, "a matrix takes only {relative: r} (one factor for the whole matrix)")
            ok = False
            continue
        else:
            mode, raw = "absolute", amp
        if mode == "relative" and is_matrix:
            size = 1
        amps: list[float] = []
        raws = raw if isinstance(raw, list) else [raw] * size
        if len(raws) != size:
            ck.fail(path, f"expected one amplitude or {size}, got {len(raws)}")
            ok = False
            continue
        for j, a in enumerate(raws):
            num = ck.number(a, path if not isinstance(raw, list) else f"{path}[{j}]")
            if num is None:
                ok = False
            elif num < 0:
                ck.fail(path, f"amplitudes must be >= 0, got {num}")
                ok = False
            else:
                amps.append(num)
        if ok:
            rules.append((str(key), mode, amps, base))
    return (seed, rules) if ok and seed is not None else None


def _apply_spread(ck: Checker, rng: np.random.Generator, rule: tuple[str, str, list[float], Any]) -> Any:
    key, mode, amps, base = rule
    path = f"fleet.template.{key}"
    if isinstance(base, list) and base and all(isinstance(r, list) for r in base):
        factor = 1.0 + amps[0] * (2.0 * float(rng.random()) - 1.0)
        out = []
        for r, row in enumerate(base):
            vals = [ck.number(x, f"{path}[{r}][{c}]") for c, x in enumerate(row)]
            if any(v is None for v in vals):
                return base
            out.append([float(v) * factor for v in vals if v is not None])
        return out
    values = base if isinstance(base, list) else [base]
    nums = [ck.number(x, path if not isinstance(base, list) else f"{path}[{j}]") for j, x in enumerate(values)]
    if any(v is None for v in nums):
        return base
    drawn = []
    for x, a in zip(nums, amps):
        u = 2.0 * float(rng.random()) - 1.0
        assert x is not None
        drawn.append(x * (1.0 + a * u) if mode == "relative" else x + a * u)
    return drawn if isinstance(base, list) else drawn[0]


_FLEET_KEYS = ("count", "graph", "template")
_FLEET_OPTIONAL = ("leader", "spread", "name_prefix")


def expand_fleet(document: Mapping[str, Any], ck: Checker) -> dict[str, Any] | None:
    """The document with ``fleet:`` replaced by ``followers:`` and ``graph:``.

    Problems go to ``ck`` with ``fleet.*`` field paths; returns None if the
    section cannot be expanded. A document without ``fleet`` is returned as is.
    """
    doc = dict(document)
    if "fleet" not in doc:
        return doc
    for clash in ("followers", "graph"):
        if clash in doc:
            ck.fail(clash, "not allowed together with fleet: (the fleet section generates it)")
    fleet = ck.mapping(doc.pop("fleet"), "fleet", _FLEET_KEYS, _FLEET_OPTIONAL)
    if fleet is None or any(k not in fleet for k in _FLEET_KEYS):
        return None
    n = _int(ck, fleet["count"], "fleet.count", 1, MAX_COUNT)
    prefix = fleet.get("name_prefix", "vessel_")
    if not isinstance(prefix, str) or not prefix[:1].isalpha() or not prefix.islower():
        ck.fail("fleet.name_prefix", f"must be a lower-case name start such as vessel_, got {prefix!r}")
        return None
    template = ck.mapping(fleet["template"], "fleet.template", TEMPLATE_KEYS, TEMPLATE_OPTIONAL)
    graph = _graph_spec(ck, fleet["graph"])
    leader = _leader_spec(ck, fleet.get("leader", {}), n)
    if n is None or template is None or graph is None or leader is None:
        return None
    rules: list[tuple[str, str, list[float], Any]] = []
    rng = np.random.default_rng(0)
    if "spread" in fleet:
        spread = _spread_rules(ck, fleet["spread"], template)
        if spread is None:
            return None
        rng = np.random.default_rng(spread[0])
        rules = spread[1]

    followers: list[dict[str, Any]] = []
    for i in range(n):
        f: dict[str, Any] = {"name": f"{prefix}{i + 1}"}
        f.update(copy.deepcopy(template))
        for rule in rules:
            _set_leaf(f, rule[0], _apply_spread(ck, rng, rule))
        followers.append(f)

    kind, params, weight, symmetric = graph
    positions = None
    if kind == "k_nearest":
        positions = _positions(ck, followers)
        if positions is None:
            return None
        if not 1 <= params["k"] <= max(1, n - 1):
            ck.fail("fleet.graph.k", f"must lie in 1..{max(1, n - 1)} (count - 1), got {params['k']}")
            return None
    try:
        edges = graph_edges(kind, n, positions=positions, **params)
    except ValueError as exc:
        ck.fail("fleet.graph", str(exc))
        return None
    A = adjacency(n, edges, weight, symmetric)
    reaches, b_weight = leader
    b = [b_weight if reaches == "all" or i + 1 in reaches else 0.0 for i in range(n)]
    doc["graph"] = {"adjacency": [[_plain(x) for x in row] for row in A.tolist()],
                    "leader_weights": [_plain(x) for x in b]}
    doc["followers"] = followers
    return doc


def _plain(x: float) -> float | int:
    """Whole numbers as ints: the expanded YAML then reads like a hand-written one."""
    return int(x) if float(x).is_integer() else float(x)


def _graph_spec(ck: Checker, value: Any) -> tuple[str, dict[str, Any], float, bool] | None:
    if isinstance(value, str):
        value = {"kind": value}
    if not isinstance(value, Mapping) or "kind" not in value:
        ck.fail("fleet.graph", f"expected a kind ({', '.join(GRAPH_KINDS)}) or a mapping with one")
        return None
    kind = ck.choice(value["kind"], "fleet.graph.kind", GRAPH_KINDS)
    if kind is None:
        return None
    required, optional = _GRAPH_PARAMS[kind]
    doc = ck.mapping(value, "fleet.graph", ("kind", *required), (*optional, "weight", "symmetric"))
    if doc is None or any(r not in doc for r in required):
        return None
    weight = ck.number(doc.get("weight", 1.0), "fleet.graph.weight", positive=True)
    symmetric = doc.get("symmetric", False)
    if not isinstance(symmetric, bool):
        ck.fail("fleet.graph.symmetric", f"expected true or false, got {symmetric!r}")
        return None
    params: dict[str, Any] = {}
    if kind == "tree":
        params["branching"] = _int(ck, doc["branching"], "fleet.graph.branching", 1, MAX_COUNT)
    elif kind == "random":
        params["p"] = ck.number(doc["p"], "fleet.graph.p")
        if params["p"] is not None and not 0.0 <= params["p"] <= 1.0:
            ck.fail("fleet.graph.p", f"must lie in [0, 1], got {params['p']}")
            params["p"] = None
        params["seed"] = _int(ck, doc["seed"], "fleet.graph.seed", 0, 2**63 - 1)
    elif kind == "k_nearest":
        params["k"] = _int(ck, doc["k"], "fleet.graph.k", 1, MAX_COUNT)
    if weight is None or any(v is None for v in params.values()):
        return None
    return str(kind), params, weight, symmetric


def _leader_spec(ck: Checker, value: Any, n: int | None) -> tuple[Any, float] | None:
    doc = ck.mapping(value, "fleet.leader", (), ("reaches", "weight"))
    if doc is None:
        return None
    weight = ck.number(doc.get("weight", 1.0), "fleet.leader.weight", positive=True)
    reaches = doc.get("reaches", "root")
    if reaches == "root":
        reaches = [1]
    elif reaches != "all":
        if not isinstance(reaches, list) or not reaches or not all(
                isinstance(x, int) and not isinstance(x, bool) for x in reaches):
            ck.fail("fleet.leader.reaches", f"expected root, all or a list of follower numbers, got {reaches!r}")
            return None
        bad = [x for x in reaches if n is not None and not 1 <= x <= n]
        if bad:
            ck.fail("fleet.leader.reaches", f"follower numbers run 1..{n}, got {bad}")
            return None
    if weight is None:
        return None
    return reaches, weight


def _positions(ck: Checker, followers: Sequence[Mapping[str, Any]]) -> NDArray[np.float64] | None:
    out = np.zeros((len(followers), 2))
    for i, f in enumerate(followers):
        eta, found = _leaf(f, "initial.eta")
        if not found or not isinstance(eta, list) or len(eta) != 3:
            ck.fail("fleet.template.initial.eta", "k_nearest needs each follower's initial eta (3 numbers)")
            return None
        for c in range(2):
            num = ck.number(eta[c], f"fleet.template.initial.eta[{c}]")
            if num is None:
                return None
            out[i, c] = num
    return out
