"""Graph helpers shared by the town statistics and the bridge's trip sampling."""

from __future__ import annotations

from collections.abc import Mapping, Set


def component_labels(succ: Mapping[str, Set[str]]) -> dict[str, int]:
    """Node -> label of its strongly connected component (Kosaraju; iterative and sorted,
    so labels are deterministic). Nodes only reached as successors are ignored. For an
    undirected graph pass both directions in ``succ`` and get connected components."""
    pred: dict[str, set[str]] = {n: set() for n in succ}
    for a, targets in succ.items():
        for b in targets:
            if b in pred:
                pred[b].add(a)
    label: dict[str, int] = {}
    for n, root in enumerate(reversed(_postorder(succ))):
        if root in label:
            continue
        label[root], todo = n, [root]
        while todo:
            for p in pred[todo.pop()]:
                if p not in label:
                    label[p] = n
                    todo.append(p)
    return label


def _postorder(succ: Mapping[str, Set[str]]) -> list[str]:
    """Nodes of ``succ`` in depth-first finishing order."""
    order, seen = [], set()
    for root in sorted(succ):
        if root in seen:
            continue
        seen.add(root)
        stack = [(root, iter(sorted(succ[root])))]
        while stack:
            node, children = stack[-1]
            nxt = next((c for c in children if c not in seen and c in succ), None)
            if nxt is None:
                order.append(node)
                stack.pop()
            else:
                seen.add(nxt)
                stack.append((nxt, iter(sorted(succ[nxt]))))
    return order
