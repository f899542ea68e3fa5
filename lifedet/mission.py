"""Load and validate a mission file (TOML) into a frozen `Mission`.

A mission is data, so that a team can change the network, instruments or volumes without
touching code. Two kinds exist:

* `bayesnet` — the Orbilander form: a Bayesian network whose root is the hidden class, a set of
  instruments that each observe several nodes, a sample chamber with integer volume levels,
  stochastic accumulation, and the paper's λ-reward.
* `tabular` — a plain POMDP with one volume level: explicit per-action outcome tables and
  per-(action, hidden state) rewards (test problems such as Tiger).

Every error names the file, the key (with the line where it can be found) and what was
expected; see `lifedet.errors.MissionError`.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from lifedet.errors import MissionError
from lifedet.tomlsource import PathT, dotted, line_of, set_value

FORMAT_VERSION = 1
SUM_TOL = 1e-9

DISCRETISATIONS = ("point", "bin")
INFORMATIVE_RULES = ("feasible", "post_volume")
DECLARATION_EFFECTS = ("terminal", "reset")
ZERO_LIKELIHOOD_RULES = ("keep_belief",)
RUNNING_COST_RULES = ("current_volume", "volume_used")
CONOPS_VARIANTS = ("algorithm1", "authors")
KERNELS = ("truncated_normal", "deterministic")
FAMILIES = ("probs", "weights", "beta", "gaussian")


# ---------------------------------------------------------------------------------------------
# data


@dataclass(frozen=True)
class Dist:
    """One distribution over a child's bins, as written in the file (before discretisation)."""

    family: str  # one of FAMILIES
    params: tuple[float, ...]
    key: str  # dotted key path, for error messages


@dataclass(frozen=True)
class Domain:
    """Numeric bins of a node: `bins` values between `lo` and `hi` (the node's physical units)."""

    lo: float
    hi: float
    bins: int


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


@dataclass(frozen=True)
class Instrument:
    """An observing action. For BN missions `observes` names the nodes and the likelihood is
    computed from the network; tabular missions give `likelihood` (K outcomes × hidden states)."""

    name: str
    long_name: str
    use: int
    observes: tuple[str, ...] = ()
    outcomes: tuple[str, ...] = ()
    likelihood: np.ndarray | None = field(default=None, repr=False)
    reward: np.ndarray | None = field(default=None, repr=False)  # tabular only, per hidden state


@dataclass(frozen=True)
class Declaration:
    """A declaring action: states that the hidden class is `declares`."""

    name: str
    declares: int
    reward: np.ndarray | None = field(default=None, repr=False)  # tabular only, per hidden state


@dataclass(frozen=True)
class Accumulation:
    """Plume fallout: mean increment `rate` (fraction of capacity), sd = sd_fraction × rate."""

    rate: float
    sd_fraction: float
    kernel: str


@dataclass(frozen=True)
class Reward:
    """The paper's reward: −λ for a wrong declaration, −τλ for a correct abiotic one, a running
    cost −(1−λ)·s/V per instrument use and accumulation, a large penalty for infeasible uses."""

    lam: float
    tau: float
    running_cost: str
    infeasible_penalty: float


@dataclass(frozen=True)
class Choices:
    """Modelling choices the paper leaves open (each an explicit key in the file)."""

    discretisation: str = "point"
    informative: str = "feasible"
    declaration: str = "terminal"
    zero_likelihood: str = "keep_belief"
    conops: str = "algorithm1"


@dataclass(frozen=True)
class Mission:
    name: str
    description: str
    kind: str  # 'bayesnet' | 'tabular'
    source: str  # file path or '<string>'
    text: str = field(repr=False)  # the TOML text, so a policy can embed the effective mission
    capacity: int  # V: volume levels are 0..V
    volume_unit: str
    hidden_states: tuple[str, ...]
    hidden_node: str | None
    prior: np.ndarray = field(repr=False)
    nodes: dict[str, Node] = field(repr=False)
    instruments: tuple[Instrument, ...]
    declarations: tuple[Declaration, ...]
    accumulation: Accumulation | None
    reward: Reward | None
    discount: float
    choices: Choices

    @property
    def n_volumes(self) -> int:
        return self.capacity + 1

    def with_overrides(self, *, lam: float | None = None, accumulation_rate: float | None = None,
                       tau: float | None = None) -> "Mission":
        """The effective mission after CLI overrides, written into the TOML text itself."""
        text = self.text
        if lam is not None:
            _need_kind(self, "bayesnet", "--lambda")
            text = set_value(text, ("reward",), "lambda", float(lam))
        if tau is not None:
            _need_kind(self, "bayesnet", "--tau")
            text = set_value(text, ("reward",), "tau", float(tau))
        if accumulation_rate is not None:
            _need_kind(self, "bayesnet", "--accumulation-rate")
            text = set_value(text, ("accumulation",), "rate", float(accumulation_rate))
        return loads(text, source=self.source)


def _need_kind(m: Mission, kind: str, flag: str) -> None:
    if m.kind != kind:
        raise MissionError(m.source, flag, f"only applies to {kind} missions; this one is {m.kind}")


# ---------------------------------------------------------------------------------------------
# reading helpers


class _Reader:
    """Typed access to the parsed TOML that raises MissionError with file, key and line."""

    def __init__(self, source: str, text: str):
        self.source, self.text = source, text

    def fail(self, path: PathT, expected: str):
        raise MissionError(self.source, dotted(path), expected, line_of(self.text, path))

    def keys(self, table: dict, path: PathT, required: set[str], optional: set[str] = frozenset()):
        if not isinstance(table, dict):
            self.fail(path, f"expected a table, got {_tname(table)}")
        for k in required:
            if k not in table:
                where = f"in [{dotted(path)}]" if path else "at the top level"
                self.fail(tuple(path) + (k,), f"missing required key (expected {where})")
        for k in table:
            if k not in required and k not in optional:
                allowed = ", ".join(sorted(set(required) | set(optional)))
                self.fail(tuple(path) + (k,), f"unknown key (allowed here: {allowed})")

    def get(self, table: dict, path: PathT, key: str, kind: str, default: Any = ...):
        p = tuple(path) + (key,)
        if key not in table:
            if default is ...:
                self.fail(p, f"missing required key, expected {kind}")
            return default
        return self.check(table[key], p, kind)

    def check(self, v: Any, p: PathT, kind: str):
        ok = {
            "str": lambda v: isinstance(v, str),
            "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
            "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
            "table": lambda v: isinstance(v, dict),
            "list": lambda v: isinstance(v, list),
            "list[str]": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
            "list[number]": lambda v: isinstance(v, list) and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v),
            "list[table]": lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v),
        }[kind]
        if not ok(v):
            self.fail(p, f"expected {_article(kind)}, got {_tname(v)} {_short(v)}")
        if kind == "number" and not math.isfinite(v):
            self.fail(p, f"expected a finite number, got {v}")
        if kind == "list[number]" and not all(math.isfinite(x) for x in v):
            self.fail(p, "expected finite numbers, got inf or nan")
        return float(v) if kind == "number" else v

    def choice(self, table: dict, path: PathT, key: str, options: tuple[str, ...], default: str):
        v = self.get(table, path, key, "str", default)
        if v not in options:
            self.fail(tuple(path) + (key,), f"expected one of {', '.join(options)}, got '{v}'")
        return v


def _article(kind: str) -> str:
    return {"str": "a string", "int": "an integer", "number": "a number", "table": "a table",
            "list": "an array", "list[str]": "an array of strings",
            "list[number]": "an array of numbers", "list[table]": "an array of tables"}[kind]


def _tname(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    return {int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)


def _short(v: Any) -> str:
    s = repr(v)
    return f"({s[:40]}...)" if len(s) > 43 else f"({s})"


# ---------------------------------------------------------------------------------------------
# loading


def default_path() -> Path:
    """The shipped default mission (the Enceladus Orbilander)."""
    return mission_path("orbilander")


def mission_path(name: str) -> Path:
    """A shipped mission by name (`orbilander`, `orbilander-authors`, `tiger`, ...)."""
    return Path(str(resources.files("lifedet") / "missions" / f"{name}.toml"))


def shipped_missions() -> list[str]:
    return sorted(p.name[:-5] for p in (resources.files("lifedet") / "missions").iterdir()
                  if p.name.endswith(".toml"))


def load(path: str | Path | None = None) -> Mission:
    """Load a mission file; `None` gives the default mission. A bare shipped name also works."""
    if path is None:
        path = default_path()
    p = Path(path)
    if not p.exists() and str(path) in shipped_missions():
        p = mission_path(str(path))
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(str(path), "<file>", "file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MissionError(str(path), "<file>", f"cannot read as UTF-8 text ({e})") from None
    return loads(text, source=str(path))


def loads(text: str, source: str = "<string>") -> Mission:
    """Parse and validate mission TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        line = None
        if "line " in msg:
            try:
                line = int(msg.split("line ")[1].split(",")[0].split(")")[0])
            except ValueError:
                pass
        raise MissionError(source, "<syntax>", f"not valid TOML: {msg}", line) from None
    r = _Reader(source, text)
    kind = r.get(data, (), "kind", "str")
    if kind not in ("bayesnet", "tabular"):
        r.fail(("kind",), f"expected 'bayesnet' or 'tabular', got '{kind}'")
    version = r.get(data, (), "format_version", "int")
    if version != FORMAT_VERSION:
        r.fail(("format_version",), f"expected {FORMAT_VERSION}, got {version}")
    if kind == "bayesnet":
        return _load_bayesnet(r, data, text, source)
    return _load_tabular(r, data, text, source)


def _common(r: _Reader, data: dict) -> tuple[str, str, float, Choices]:
    name = r.get(data, (), "name", "str")
    desc = r.get(data, (), "description", "str", "")
    discount = r.get(data, (), "discount", "number")
    if not 0.0 < discount < 1.0:
        r.fail(("discount",), f"expected a number in (0, 1), got {discount}")
    ch = r.get(data, (), "choices", "table", {})
    r.keys(ch, ("choices",), set(), {"discretisation", "informative", "declaration",
                                      "zero_likelihood", "conops"})
    choices = Choices(
        discretisation=r.choice(ch, ("choices",), "discretisation", DISCRETISATIONS, "point"),
        informative=r.choice(ch, ("choices",), "informative", INFORMATIVE_RULES, "feasible"),
        declaration=r.choice(ch, ("choices",), "declaration", DECLARATION_EFFECTS, "terminal"),
        zero_likelihood=r.choice(ch, ("choices",), "zero_likelihood", ZERO_LIKELIHOOD_RULES,
                                 "keep_belief"),
        conops=r.choice(ch, ("choices",), "conops", CONOPS_VARIANTS, "algorithm1"),
    )
    return name, desc, discount, choices


def _load_bayesnet(r: _Reader, data: dict, text: str, source: str) -> Mission:
    r.keys(data, (), {"format_version", "kind", "name", "discount", "chamber", "hidden", "nodes",
                      "instruments", "accumulation", "reward"}, {"description", "choices"})
    name, desc, discount, choices = _common(r, data)

    ch = r.get(data, (), "chamber", "table")
    r.keys(ch, ("chamber",), {"capacity"}, {"volume_unit"})
    capacity = r.get(ch, ("chamber",), "capacity", "int")
    if capacity < 1:
        r.fail(("chamber", "capacity"), f"expected a positive integer number of volume units, got {capacity}")
    unit = r.get(ch, ("chamber",), "volume_unit", "str", "1 unit")

    hid = r.get(data, (), "hidden", "table")
    r.keys(hid, ("hidden",), {"node"})
    hidden_node = r.get(hid, ("hidden",), "node", "str")

    nodes = _load_nodes(r, r.get(data, (), "nodes", "table"), choices.discretisation)
    if hidden_node not in nodes:
        r.fail(("hidden", "node"), f"expected the name of a node in [nodes], got '{hidden_node}'")
    hn = nodes[hidden_node]
    if hn.parents:
        r.fail(("nodes", hidden_node, "parents"), "the hidden node must be a root (no parents)")
    prior = hn.cpd.copy()
    if np.any(prior <= 0):
        r.fail(("nodes", hidden_node, "cpd"), "the prior must give every hidden class a positive "
                                              "probability")
    _check_ancestry(r, nodes, hidden_node)

    instruments = []
    seen = set()
    inst_list = r.get(data, (), "instruments", "list[table]")
    if not inst_list:
        r.fail(("instruments",), "expected at least one [[instruments]] table")
    for i, t in enumerate(inst_list):
        p = ("instruments", i)
        r.keys(t, p, {"name", "observes", "use"}, {"long_name"})
        iname = r.get(t, p, "name", "str")
        if iname in seen:
            r.fail(p + ("name",), f"instrument names must be unique; '{iname}' appears twice")
        seen.add(iname)
        obs = r.get(t, p, "observes", "list[str]")
        if not obs:
            r.fail(p + ("observes",), "expected at least one observed node")
        for o in obs:
            if o not in nodes:
                r.fail(p + ("observes",), f"unknown node '{o}' (nodes: {', '.join(nodes)})")
            if o == hidden_node:
                r.fail(p + ("observes",), f"an instrument cannot observe the hidden node '{o}'")
        if len(set(obs)) != len(obs):
            r.fail(p + ("observes",), "a node is listed twice")
        use = t.get("use")
        if isinstance(use, bool) or not isinstance(use, int) or use < 0:
            r.fail(p + ("use",), f"expected a non-negative integer number of volume units, "
                                 f"got {_tname(use)} {_short(use)}")
        if use > capacity:
            r.fail(p + ("use",), f"expected at most the chamber capacity ({capacity}), got {use}")
        instruments.append(Instrument(name=iname, long_name=r.get(t, p, "long_name", "str", iname),
                                      use=int(use), observes=tuple(obs)))

    acc = r.get(data, (), "accumulation", "table")
    r.keys(acc, ("accumulation",), {"rate"}, {"sd_fraction", "kernel"})
    rate = r.get(acc, ("accumulation",), "rate", "number")
    if not 0.0 < rate <= 1.0:
        r.fail(("accumulation", "rate"), f"expected a fraction of capacity in (0, 1], got {rate}")
    sdf = r.get(acc, ("accumulation",), "sd_fraction", "number", 0.5)
    if sdf < 0:
        r.fail(("accumulation", "sd_fraction"), f"expected a non-negative number, got {sdf}")
    kernel = r.choice(acc, ("accumulation",), "kernel", KERNELS, "truncated_normal")
    if kernel == "truncated_normal" and sdf == 0:
        r.fail(("accumulation", "sd_fraction"), "expected > 0 for the truncated_normal kernel "
                                                "(use kernel = \"deterministic\" for no spread)")

    rw = r.get(data, (), "reward", "table")
    r.keys(rw, ("reward",), {"lambda"}, {"tau", "running_cost", "infeasible_penalty"})
    lam = r.get(rw, ("reward",), "lambda", "number")
    if not 0.0 <= lam <= 1.0:
        r.fail(("reward", "lambda"), f"expected a number in [0, 1], got {lam}")
    tau = r.get(rw, ("reward",), "tau", "number", 0.0)
    if not 0.0 <= tau <= 1.0:
        r.fail(("reward", "tau"), f"expected a number in [0, 1], got {tau}")
    pen = r.get(rw, ("reward",), "infeasible_penalty", "number", -10000.0)
    if pen >= 0:
        r.fail(("reward", "infeasible_penalty"), f"expected a negative number, got {pen}")
    reward = Reward(lam=lam, tau=tau,
                    running_cost=r.choice(rw, ("reward",), "running_cost", RUNNING_COST_RULES,
                                          "current_volume"),
                    infeasible_penalty=pen)

    hidden_states = hn.states
    decls = tuple(Declaration(name=f"declare-{s}", declares=k) for k, s in enumerate(hidden_states))
    return Mission(name=name, description=desc, kind="bayesnet", source=source, text=text,
                   capacity=capacity, volume_unit=unit, hidden_states=hidden_states,
                   hidden_node=hidden_node, prior=prior, nodes=nodes,
                   instruments=tuple(instruments), declarations=decls,
                   accumulation=Accumulation(rate=rate, sd_fraction=sdf, kernel=kernel),
                   reward=reward, discount=discount, choices=choices)


def _load_nodes(r: _Reader, table: dict, discretisation: str) -> dict[str, Node]:
    from lifedet.bayesnet import discretise  # numpy/scipy only; pgmpy is not imported here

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
    cycle = _find_cycle(parents_of)
    if cycle:
        r.fail(("nodes", cycle[0], "parents"),
               "the network has a cycle: " + " -> ".join(cycle + [cycle[0]]) + " (expected a DAG)")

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

        def disc(dist: Dist) -> np.ndarray:
            if dist.family in ("beta", "gaussian") and dom is None:
                r.fail(cp, f"family '{dist.family}' needs a numeric 'domain' on node '{nname}'")
            try:
                return discretise(dist, dom, card, discretisation)
            except ValueError as e:
                r.fail(tuple(_split(dist.key)), str(e))

        if fam_keys:
            if par:
                r.fail(cp, f"node '{nname}' has parents {list(par)}: expected 'given', 'product' "
                           "or 'table', not a single distribution")
            dist = _read_dist(r, cpd_t, cp, card)
            cpd = disc(dist)
            form, given = "dist", dist
        elif forms[0] == "table":
            r.keys(cpd_t, cp, {"table"})
            arr = _read_nested(r, cpd_t["table"], cp + ("table",), pcards + (card,))
            _check_rows(r, arr, cp + ("table",))
            cpd, form, given = arr, "table", None
        elif forms[0] == "given":
            r.keys(cpd_t, cp, {"given"})
            if not par:
                r.fail(cp + ("given",), "'given' needs parents; a root node takes a distribution")
            given = _read_given(r, cpd_t["given"], cp + ("given",), pcards, card)
            flat = np.empty((int(np.prod(pcards)), card))
            for idx, dist in enumerate(_flatten(given, len(pcards))):
                flat[idx] = disc(dist)
            cpd, form = flat.reshape(pcards + (card,)), "given"
        else:
            r.keys(cpd_t, cp, {"product"})
            facs = r.check(cpd_t["product"], cp + ("product",), "list[table]")
            if [f.get("parent") for f in facs] != list(par):
                r.fail(cp + ("product",), f"expected one factor per parent in the order {list(par)}, "
                                          f"got {[f.get('parent') for f in facs]}")
            comps = []
            for fi, f in enumerate(facs):
                fp = cp + ("product", fi)
                r.keys(f, fp, {"parent", "given"})
                g = _read_given(r, f["given"], fp + ("given",), (cards[f["parent"]],), card)
                comps.append((f["parent"], tuple(disc(d) for d in g), g))
            cpd = _product_of_experts([c[1] for c in comps], card)
            if not np.all(cpd.sum(axis=-1) > 0):
                r.fail(cp + ("product",), "a parent combination gives all-zero weights (the "
                                          "factors have disjoint support)")
            cpd = cpd / cpd.sum(axis=-1, keepdims=True)
            form, given = "product", tuple((c[0], c[2]) for c in comps)
        if not np.all(np.isfinite(cpd)):
            r.fail(cp, "the CPD has non-finite entries after discretisation")
        nodes[nname] = Node(name=nname, meaning=r.get(t, p, "meaning", "str", ""), parents=par,
                            states=states_of[nname], domain=dom, form=form, given=given, cpd=cpd)
    return nodes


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


def _read_dist(r: _Reader, t: dict, p: PathT, card: int, interp_n: int | None = None) -> Any:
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


def _check_dist(r: _Reader, d: Dist, p: PathT, card: int) -> Dist:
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


def _read_given(r: _Reader, v: Any, p: PathT, pcards: tuple[int, ...], card: int) -> Any:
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
        r.fail(p, f"expected an array of {pcards[0]} distributions, got {_tname(v)}")
    if len(v) != pcards[0]:
        r.fail(p, f"expected {pcards[0]} entries (one per value of the parent), got {len(v)}")
    if len(pcards) == 1:
        out = []
        for i, t in enumerate(v):
            if not isinstance(t, dict):
                r.fail(tuple(p) + (i,), f"expected a distribution table, got {_tname(t)}")
            out.append(_read_dist(r, t, tuple(p) + (i,), card))
        return tuple(out)
    return tuple(_read_given(r, x, tuple(p) + (i,), pcards[1:], card) for i, x in enumerate(v))


def _flatten(given: Any, depth: int) -> list[Dist]:
    if depth == 1:
        return list(given)
    return [d for g in given for d in _flatten(g, depth - 1)]


def _read_nested(r: _Reader, v: Any, p: PathT, shape: tuple[int, ...]) -> np.ndarray:
    def walk(x, q, sh):
        if not isinstance(x, list) or len(x) != sh[0]:
            r.fail(q, f"expected an array of {sh[0]} entries (table shape {list(shape)}), got "
                      f"{_tname(x)}{' of ' + str(len(x)) if isinstance(x, list) else ''}")
        if len(sh) == 1:
            return r.check(x, q, "list[number]")
        return [walk(y, tuple(q) + (i,), sh[1:]) for i, y in enumerate(x)]

    return np.asarray(walk(v, p, shape), dtype=float)


def _check_rows(r: _Reader, arr: np.ndarray, p: PathT) -> None:
    if np.any(arr < 0):
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0][:-1])
        r.fail(tuple(p) + idx, "expected non-negative probabilities")
    s = arr.sum(axis=-1)
    bad = np.argwhere(np.abs(s - 1.0) > SUM_TOL)
    if len(bad):
        idx = tuple(int(i) for i in bad[0])
        r.fail(tuple(p) + idx, f"a CPD column must sum to 1 within {SUM_TOL:g}; it sums to "
                               f"{float(s[idx])!r}")


def _product_of_experts(factors: list[tuple[np.ndarray, ...]], card: int) -> np.ndarray:
    """P(child=k | p1=a, p2=b, ...) ∝ f_a(k)·g_b(k)·...: the authors' JointCategorical, with the
    parents in their intended order (the first parent's component indexed by the first parent)."""
    out = np.ones((1,) * 0 + (card,))
    for comps in factors:
        stack = np.stack(comps)  # (n_parent_values, card)
        out = out[..., None, :] * stack
    return out


def _find_cycle(parents_of: dict[str, tuple[str, ...]]) -> list[str] | None:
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


def _check_ancestry(r: _Reader, nodes: dict[str, Node], hidden: str) -> None:
    """Every root other than the hidden node would be an unconditioned input; allowed, but every
    node must have the hidden node as an ancestor or it carries no information."""
    for n in nodes.values():
        if not n.parents and n.name != hidden:
            r.fail(("nodes", n.name, "parents"), f"every node other than the hidden node "
                                                 f"'{hidden}' must have parents")


def _load_tabular(r: _Reader, data: dict, text: str, source: str) -> Mission:
    r.keys(data, (), {"format_version", "kind", "name", "discount", "hidden_states", "prior",
                      "actions"}, {"description", "choices"})
    name, desc, discount, choices = _common(r, data)
    hs = r.get(data, (), "hidden_states", "list[str]")
    if len(hs) < 2 or len(set(hs)) != len(hs):
        r.fail(("hidden_states",), "expected at least two distinct names")
    ny = len(hs)
    prior = np.asarray(r.get(data, (), "prior", "list[number]"), dtype=float)
    if prior.shape != (ny,) or np.any(prior < 0) or abs(prior.sum() - 1) > SUM_TOL:
        r.fail(("prior",), f"expected {ny} non-negative probabilities summing to 1")
    instruments, decls = [], []
    seen = set()
    for i, t in enumerate(r.get(data, (), "actions", "list[table]")):
        p = ("actions", i)
        kind = r.get(t, p, "kind", "str")
        aname = r.get(t, p, "name", "str")
        if aname in seen:
            r.fail(p + ("name",), f"action names must be unique; '{aname}' appears twice")
        seen.add(aname)
        rew = np.asarray(r.get(t, p, "reward", "list[number]"), dtype=float)
        if rew.shape != (ny,):
            r.fail(p + ("reward",), f"expected {ny} rewards (one per hidden state)")
        if kind == "observe":
            r.keys(t, p, {"name", "kind", "outcomes", "likelihood", "reward"}, {"long_name"})
            outs = r.get(t, p, "outcomes", "list[str]")
            lik = _read_nested(r, t["likelihood"], p + ("likelihood",), (ny, len(outs)))
            _check_rows(r, lik, p + ("likelihood",))
            instruments.append(Instrument(name=aname, long_name=r.get(t, p, "long_name", "str", aname),
                                          use=0, outcomes=tuple(outs), likelihood=lik.T.copy(),
                                          reward=rew))
        elif kind == "declare":
            r.keys(t, p, {"name", "kind", "declares", "reward"})
            dec = r.get(t, p, "declares", "str")
            if dec not in hs:
                r.fail(p + ("declares",), f"expected one of the hidden states {hs}, got '{dec}'")
            decls.append(Declaration(name=aname, declares=hs.index(dec), reward=rew))
        else:
            r.fail(p + ("kind",), f"expected 'observe' or 'declare', got '{kind}'")
    if not instruments and not decls:
        r.fail(("actions",), "expected at least one action")
    return Mission(name=name, description=desc, kind="tabular", source=source, text=text,
                   capacity=0, volume_unit="", hidden_states=tuple(hs), hidden_node=None,
                   prior=prior, nodes={}, instruments=tuple(instruments),
                   declarations=tuple(decls), accumulation=None, reward=None,
                   discount=discount, choices=choices)
