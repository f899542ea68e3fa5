"""The CPD sub-language of mission files: nodes, their states or numeric domains, and CPDs.

A node's CPD is written as one of:

* a distribution (`probs`, `weights`, `beta`, `gaussian`) — root nodes only;
* `given` — one distribution per value of the parent(s), nested one level per parent; for a
  single parent a `beta`/`gaussian` may give `{ from = [...], to = [...] }`, parameters
  interpolated linearly over the parent's values;
* `product` — the authors' product of experts, one `given` factor per parent in the listed
  order: P(child | p1, p2) ∝ f_p1 · g_p2 (docs/model.md §4.3);
* `table` — the explicit array, shape (*parent cardinalities, child cardinality).

`load_nodes` validates the whole network (parents exist, no cycle, every row sums to 1) and
compiles every CPD into an array whose last axis is the child. Every error names the file, the
key and its line (`lifedet.tomlsource.Reader`). The arrays of Beta/Gaussian CPDs come from the
CPD memo (`lifedet.cpdcache`) when it holds them, so that a warm command imports no scipy.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lifedet import cpdcache
from lifedet.distributions import FAMILIES, Dist, Domain, discretise, flatten, product_of_experts
from lifedet.tomlsource import PathT, Reader, dotted, tname

SUM_TOL = 1e-9


@dataclass(frozen=True)
class Node:
    """A BN node. `cpd` is compiled: shape (*parent cardinalities, cardinality), last axis the
    child, every row summing to 1. `form` records how it was written (for plots and the
    continuous test network): 'dist' (root), 'given', 'product' or 'table'."""

    name: str
    meaning: str
    parents: tuple[str, ...]
    states: tuple[str, ...]
    domain: Domain | None
    form: str
    given: Any  # nested tuples of Dist (form 'given' / 'dist'), or tuple of (parent, tuple[Dist]) for 'product'
    cpd: np.ndarray = field(repr=False)

    @property
    def card(self) -> int:
        return len(self.states)



def load_nodes(r: Reader, table: dict, discretisation: str) -> dict[str, Node]:
    raw: dict[str, dict] = {}
    for nname, t in table.items():
        p = ("nodes", nname)
        r.keys(t, p, {"cpd"}, {"meaning", "parents", "states", "domain"})
        if ("states" in t) == ("domain" in t):
            r.fail(p, "expected exactly one of 'states' (named values) or 'domain' (numeric bins)")
        raw[nname] = t
    if not raw:
        r.fail(("nodes",), "expected at least one node")

    # cardinalities first: parents may be declared after their children
    cards: dict[str, int] = {}
    states_of: dict[str, tuple[str, ...]] = {}
    domains: dict[str, Domain | None] = {}
    for nname, t in raw.items():
        p = ("nodes", nname)
        if "states" in t:
            st = r.get(t, p, "states", "list[str]")
            if len(st) < 2 or len(set(st)) != len(st):
                r.fail(p + ("states",), "expected at least two distinct state names")
            states_of[nname], domains[nname] = tuple(st), None
        else:
            d = r.get(t, p, "domain", "table")
            r.keys(d, p + ("domain",), {"lo", "hi", "bins"})
            lo = r.get(d, p + ("domain",), "lo", "number")
            hi = r.get(d, p + ("domain",), "hi", "number")
            bins = r.get(d, p + ("domain",), "bins", "int")
            if bins < 2:
                r.fail(p + ("domain", "bins"), f"expected an integer >= 2, got {bins}")
            if not hi > lo:
                r.fail(p + ("domain",), f"expected hi > lo, got lo={lo}, hi={hi}")
            domains[nname] = Domain(lo, hi, bins)
            states_of[nname] = tuple(_bin_label(lo, hi, bins, k) for k in range(bins))
        cards[nname] = len(states_of[nname])

    parents_of: dict[str, tuple[str, ...]] = {}
    for nname, t in raw.items():
        p = ("nodes", nname)
        par = r.get(t, p, "parents", "list[str]", [])
        for q in par:
            if q not in raw:
                r.fail(p + ("parents",), f"unknown parent '{q}' (nodes: {', '.join(raw)})")
            if q == nname:
                r.fail(p + ("parents",), f"node '{nname}' lists itself as a parent")
        if len(set(par)) != len(par):
            r.fail(p + ("parents",), "a parent is listed twice")
        parents_of[nname] = tuple(par)
    cycle = find_cycle(parents_of)
    if cycle:
        r.fail(("nodes", cycle[0], "parents"),
               "the network has a cycle: " + " -> ".join(cycle + [cycle[0]]) + " (expected a DAG)")

    # the memo (lifedet.cpdcache) of the continuous nodes' arrays: on a hit every node is still
    # read and checked below, only their arithmetic (discretise: scipy.special; the product of
    # experts) is skipped. The key is what those arrays are a function of: the nodes' own tables
    # and shapes (their parents' cardinalities) and the discretisation.
    shapes = {n: tuple(cards[q] for q in parents_of[n]) + (cards[n],) for n, t in raw.items()
              if _continuous(t.get("cpd"))}
    memo_key = memo = None
    if shapes and cpdcache.enabled():
        try:
            memo_key = cpdcache.key({n: {"node": raw[n], "shape": list(shapes[n])} for n in shapes},
                                    discretisation)
        except (TypeError, ValueError):  # pragma: no cover - tomllib yields only JSON-able values
            memo_key = None
        if memo_key is not None:
            memo = cpdcache.load(memo_key, shapes)

    nodes: dict[str, Node] = {}
    for nname, t in raw.items():
        p = ("nodes", nname)
        par = parents_of[nname]
        pcards = tuple(cards[q] for q in par)
        card = cards[nname]
        dom = domains[nname]
        cpd_t = r.get(t, p, "cpd", "table")
        cp = p + ("cpd",)
        forms = [k for k in ("given", "product", "table") if k in cpd_t]
        fam_keys = [k for k in FAMILIES if k in cpd_t]
        if len(forms) + (1 if fam_keys else 0) != 1:
            r.fail(cp, "expected exactly one of: a distribution (probs/weights/beta/gaussian, root "
                       "nodes only), 'given', 'product' or 'table'")
        known = memo.get(nname) if memo is not None else None  # the memoised array, if any

        def check(dist: Dist) -> None:
            if dist.family in ("beta", "gaussian") and dom is None:
                r.fail(cp, f"family '{dist.family}' needs a numeric 'domain' on node '{nname}'")

        def disc(dist: Dist) -> np.ndarray:
            check(dist)
            try:
                return discretise(dist, dom, card, discretisation)
            except ValueError as e:
                r.fail(tuple(_split(dist.key)), str(e))

        if fam_keys:
            if par:
                r.fail(cp, f"node '{nname}' has parents {list(par)}: expected 'given', 'product' "
                           "or 'table', not a single distribution")
            dist = _read_dist(r, cpd_t, cp, card)
            if known is not None:
                check(dist)
                cpd = known
            else:
                cpd = disc(dist)
            form, given = "dist", dist
        elif forms[0] == "table":
            r.keys(cpd_t, cp, {"table"})
            arr = read_nested(r, cpd_t["table"], cp + ("table",), pcards + (card,))
            check_rows(r, arr, cp + ("table",))
            cpd, form, given = arr, "table", None
        elif forms[0] == "given":
            r.keys(cpd_t, cp, {"given"})
            if not par:
                r.fail(cp + ("given",), "'given' needs parents; a root node takes a distribution")
            given = _read_given(r, cpd_t["given"], cp + ("given",), pcards, card)
            if known is not None:
                for dist in flatten(given, len(pcards)):
                    check(dist)
                cpd = known
            else:
                flat = np.empty((int(np.prod(pcards)), card))
                for idx, dist in enumerate(flatten(given, len(pcards))):
                    flat[idx] = disc(dist)
                cpd = flat.reshape(pcards + (card,))
            form = "given"
        else:
            r.keys(cpd_t, cp, {"product"})
            facs = r.check(cpd_t["product"], cp + ("product",), "list[table]")
            if [f.get("parent") for f in facs] != list(par):
                r.fail(cp + ("product",), f"expected one factor per parent in the order {list(par)}, "
                                          f"got {[f.get('parent') for f in facs]}")
            comps: list[tuple[str, tuple, Any]] = []
            for fi, f in enumerate(facs):
                fp = cp + ("product", fi)
                r.keys(f, fp, {"parent", "given"})
                g = _read_given(r, f["given"], fp + ("given",), (cards[f["parent"]],), card)
                if known is not None:
                    for d in g:
                        check(d)
                    comps.append((f["parent"], (), g))
                else:
                    comps.append((f["parent"], tuple(disc(d) for d in g), g))
            if known is not None:
                cpd = known
            else:
                cpd = product_of_experts([c[1] for c in comps], card)
                if not np.all(cpd.sum(axis=-1) > 0):
                    r.fail(cp + ("product",), "a parent combination gives all-zero weights (the "
                                              "factors have disjoint support)")
                cpd = cpd / cpd.sum(axis=-1, keepdims=True)
            form, given = "product", tuple((c[0], c[2]) for c in comps)
        if not np.all(np.isfinite(cpd)):
            r.fail(cp, "the CPD has non-finite entries after discretisation")
        nodes[nname] = Node(name=nname, meaning=r.get(t, p, "meaning", "str", ""), parents=par,
                            states=states_of[nname], domain=dom, form=form, given=given, cpd=cpd)
    if memo_key is not None and memo is None:
        cpdcache.store(memo_key, {n: nodes[n].cpd for n in shapes})
    return nodes


def _continuous(v: Any) -> bool:
    """Whether a node's raw `cpd` value names a beta or gaussian anywhere (a root's
    distribution, a `given` row, a `product` factor): the CPDs whose arrays need scipy, and the
    ones the memo keeps."""
    if isinstance(v, dict):
        return any(k in ("beta", "gaussian") or _continuous(x) for k, x in v.items())
    if isinstance(v, list):
        return any(_continuous(x) for x in v)
    return False


def _split(key: str) -> list[str | int]:
    out: list[str | int] = []
    for part in key.split("."):
        while "[" in part:
            head, rest = part.split("[", 1)
            if head:
                out.append(head)
            idx, part = rest.split("]", 1)
            out.append(int(idx))
        if part:
            out.append(part)
    return out


def _bin_label(lo: float, hi: float, bins: int, k: int) -> str:
    if float(lo).is_integer() and float(hi).is_integer() and hi - lo == bins - 1:
        return str(int(lo) + k)  # integer counts, e.g. amino-acid diversity 0..22
    w = (hi - lo) / bins
    return f"[{lo + k * w:.4g}, {lo + (k + 1) * w:.4g})"


def _read_dist(r: Reader, t: dict, p: PathT, card: int, interp_n: int | None = None) -> Any:
    """A distribution spec: exactly one family key. With `interp_n`, beta/gaussian params may be
    `{ from = [...], to = [...] }`, giving `interp_n` specs interpolated linearly."""
    fams = [k for k in FAMILIES if k in t]
    if len(fams) != 1:
        r.fail(p, f"expected exactly one of {', '.join(FAMILIES)}, got {sorted(t)}")
    fam = fams[0]
    r.keys(t, p, {fam})
    v = t[fam]
    fp = tuple(p) + (fam,)
    if isinstance(v, dict):
        if interp_n is None or fam not in ("beta", "gaussian"):
            r.fail(fp, "a { from, to } parameter range is only allowed for beta/gaussian in a "
                       "single-parent 'given'")
        r.keys(v, fp, {"from", "to"})
        a = r.check(v["from"], fp + ("from",), "list[number]")
        b = r.check(v["to"], fp + ("to",), "list[number]")
        if len(a) != 2 or len(b) != 2:
            r.fail(fp, "expected two parameters in 'from' and in 'to'")
        out = []
        for i in range(interp_n):
            w = i / (interp_n - 1) if interp_n > 1 else 0.0
            params = tuple(float(a[j] + w * (b[j] - a[j])) for j in range(2))
            out.append(_check_dist(r, Dist(fam, params, dotted(fp)), fp, card))
        return tuple(out)
    vals = r.check(v, fp, "list[number]")
    return _check_dist(r, Dist(fam, tuple(float(x) for x in vals), dotted(fp)), fp, card)


def _check_dist(r: Reader, d: Dist, p: PathT, card: int) -> Dist:
    if d.family in ("probs", "weights"):
        if len(d.params) != card:
            r.fail(p, f"expected {card} values (one per state of the node), got {len(d.params)}")
        if any(x < 0 for x in d.params):
            r.fail(p, "expected non-negative values")
        s = sum(d.params)
        if d.family == "probs" and abs(s - 1.0) > SUM_TOL:
            r.fail(p, f"probabilities must sum to 1 within {SUM_TOL:g}; they sum to {s!r}")
        if d.family == "weights" and s <= 0:
            r.fail(p, "expected at least one positive weight")
    else:
        if len(d.params) != 2:
            r.fail(p, f"expected two parameters for {d.family}, got {len(d.params)}")
        if d.family == "beta" and not (d.params[0] > 0 and d.params[1] > 0):
            r.fail(p, f"beta parameters must be positive, got {list(d.params)}")
        if d.family == "gaussian" and not d.params[1] > 0:
            r.fail(p, f"gaussian sd must be positive, got {d.params[1]}")
    return d


def _read_given(r: Reader, v: Any, p: PathT, pcards: tuple[int, ...], card: int) -> Any:
    """Per-parent-value distributions: nested arrays (one level per parent) of specs, or, for a
    single parent, one spec with interpolated parameters."""
    if isinstance(v, dict):
        if len(pcards) != 1:
            r.fail(p, "an interpolated spec is only allowed for a single parent")
        out = _read_dist(r, v, p, card, interp_n=pcards[0])
        if isinstance(out, Dist):
            r.fail(p, f"expected {pcards[0]} distributions (one per parent value) or a "
                      "{ from, to } parameter range")
        return out
    if not isinstance(v, list):
        r.fail(p, f"expected an array of {pcards[0]} distributions, got {tname(v)}")
    if len(v) != pcards[0]:
        r.fail(p, f"expected {pcards[0]} entries (one per value of the parent), got {len(v)}")
    if len(pcards) == 1:
        out = []
        for i, t in enumerate(v):
            if not isinstance(t, dict):
                r.fail(tuple(p) + (i,), f"expected a distribution table, got {tname(t)}")
            out.append(_read_dist(r, t, tuple(p) + (i,), card))
        return tuple(out)
    return tuple(_read_given(r, x, tuple(p) + (i,), pcards[1:], card) for i, x in enumerate(v))


def read_nested(r: Reader, v: Any, p: PathT, shape: tuple[int, ...]) -> np.ndarray:
    def walk(x, q, sh):
        if not isinstance(x, list) or len(x) != sh[0]:
            r.fail(q, f"expected an array of {sh[0]} entries (table shape {list(shape)}), got "
                      f"{tname(x)}{' of ' + str(len(x)) if isinstance(x, list) else ''}")
        if len(sh) == 1:
            return r.check(x, q, "list[number]")
        return [walk(y, tuple(q) + (i,), sh[1:]) for i, y in enumerate(x)]

    return np.asarray(walk(v, p, shape), dtype=float)


def check_rows(r: Reader, arr: np.ndarray, p: PathT) -> None:
    if np.any(arr < 0):
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0][:-1])
        r.fail(tuple(p) + idx, "expected non-negative probabilities")
    s = arr.sum(axis=-1)
    bad = np.argwhere(np.abs(s - 1.0) > SUM_TOL)
    if len(bad):
        idx = tuple(int(i) for i in bad[0])
        r.fail(tuple(p) + idx, f"a CPD column must sum to 1 within {SUM_TOL:g}; it sums to "
                               f"{float(s[idx])!r}")


def find_cycle(parents_of: dict[str, tuple[str, ...]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for q in parents_of[n]:
            if state.get(q) == 1:
                return stack[stack.index(q):][::-1]
            if q not in state:
                c = visit(q)
                if c:
                    return c
        stack.pop()
        state[n] = 2
        return None

    for n in parents_of:
        if n not in state:
            c = visit(n)
            if c:
                return c
    return None
