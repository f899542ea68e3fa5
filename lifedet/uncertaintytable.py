"""The optional `[uncertainty]` table of a bayesnet mission: its schema and its parser.

The mission loader (`lifedet.mission`) calls `parse` while it validates a bayesnet mission, so
a bad entry fails with its key and line like every other key. The table is *not* part of the
model (no fingerprint moves with it); it says how far each expert CPD may be off. What the
three mechanisms mean and how a perturbed mission is drawn from the table is in
`lifedet.uncertainty`, one layer up: it needs a parsed mission to draw from, while this module
is needed to parse one.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lifedet.cpds import Node
from lifedet.distributions import Dist, flatten
from lifedet.tomlsource import Reader

KEYS = ("spread", "temper", "concentration")
MAX_SPREAD = 1.0  # exp(±1 sd) is already a factor of 2.7 on a parameter
MAX_TEMPER = 1.0


@dataclass(frozen=True)
class NodeUncertainty:
    """How one node's CPD may vary (0 / None: that mechanism is off)."""

    node: str
    spread: float = 0.0
    temper: float = 0.0
    concentration: float | None = None

    @property
    def active(self) -> bool:
        return self.spread > 0 or self.temper > 0 or self.concentration is not None


@dataclass(frozen=True)
class Uncertainty:
    """The parsed `[uncertainty]` table: per node, in the mission's node order."""

    nodes: tuple[NodeUncertainty, ...] = ()
    description: str = ""

    @property
    def is_zero(self) -> bool:
        """No mechanism is active: every draw is the nominal mission."""
        return not any(n.active for n in self.nodes)

    def of(self, node: str) -> NodeUncertainty | None:
        return next((n for n in self.nodes if n.node == node), None)

    def to_dict(self) -> dict[str, Any]:
        return {"description": self.description,
                "nodes": {n.node: {"spread": n.spread, "temper": n.temper,
                                   "concentration": n.concentration} for n in self.nodes}}


# ---------------------------------------------------------------------------------------------
# parsing (called by lifedet.mission while it loads a bayesnet mission)


def parse(r: Reader, table: Any, nodes: dict[str, Node]) -> Uncertainty:
    """Validate `[uncertainty]`; every error names the key and its line (`MissionError`)."""
    p: tuple[str, ...] = ("uncertainty",)
    r.keys(table, p, set(), {"description", "nodes"})
    desc = r.get(table, p, "description", "str", "")
    per = r.get(table, p, "nodes", "table", {})
    out = []
    for name, t in per.items():
        q = p + ("nodes", name)
        if name not in nodes:
            r.fail(q, f"unknown node '{name}' (nodes: {', '.join(nodes)})")
        r.keys(t, q, set(), set(KEYS))
        if not t:
            r.fail(q, f"expected at least one of {', '.join(KEYS)}")
        spread = r.get(t, q, "spread", "number", 0.0)
        if not 0.0 <= spread <= MAX_SPREAD:
            r.fail(q + ("spread",), f"expected a relative spread in [0, {MAX_SPREAD:g}], got {spread:g}")
        if spread > 0 and not _has_parameters(nodes[name]):
            r.fail(q + ("spread",), f"node '{name}' has no beta or gaussian parameters to spread "
                                    "(use concentration or temper for probs, weights and tables)")
        temper = r.get(t, q, "temper", "number", 0.0)
        if not 0.0 <= temper <= MAX_TEMPER:
            r.fail(q + ("temper",), f"expected a log-exponent spread in [0, {MAX_TEMPER:g}], got {temper:g}")
        conc = r.get(t, q, "concentration", "number", None)
        if conc is not None and not conc > 0:
            r.fail(q + ("concentration",), f"expected a positive Dirichlet concentration, got {conc:g}")
        out.append(NodeUncertainty(node=name, spread=spread, temper=temper, concentration=conc))
    order = {n: k for k, n in enumerate(nodes)}
    return Uncertainty(nodes=tuple(sorted(out, key=lambda n: order[n.node])), description=desc)


def _dists(node: Node) -> list[Dist]:
    if node.form == "dist":
        return [node.given]
    if node.form == "given":
        return flatten(node.given, len(node.parents))
    if node.form == "product":
        return [d for _, g in node.given for d in g]
    return []


def _has_parameters(node: Node) -> bool:
    return any(d.family in ("beta", "gaussian") for d in _dists(node))
