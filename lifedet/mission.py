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

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from lifedet.belief import ZERO_LIKELIHOOD_RULES
from lifedet.cpds import SUM_TOL, Node, check_rows, load_nodes, read_nested
from lifedet.distributions import DISCRETISATIONS
from lifedet.errors import MissionError
from lifedet.resources import Resources
from lifedet.resources import parse as parse_resources
from lifedet.rules import Names, Rules
from lifedet.rules import parse as parse_rules
from lifedet.tomlsource import Reader, set_value, short, tname
from lifedet.uncertaintytable import Uncertainty
from lifedet.uncertaintytable import parse as parse_uncertainty
from lifedet.vocab import (
    ConopsVariant,
    DeclarationEffect,
    Discretisation,
    Informative,
    KernelShape,
    MissionKind,
    RunningCost,
    ZeroLikelihood,
)

FORMAT_VERSION = 1

INFORMATIVE_RULES = tuple(Informative)
DECLARATION_EFFECTS = tuple(DeclarationEffect)
RUNNING_COST_RULES = tuple(RunningCost)
CONOPS_VARIANTS = tuple(ConopsVariant)
KERNELS = tuple(KernelShape)


# ---------------------------------------------------------------------------------------------
# data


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
    energy: int = 0  # energy units drawn per run ([resources.energy] only)


@dataclass(frozen=True)
class Declaration:
    """A declaring action: states that the hidden class is `declares`."""

    name: str
    declares: int
    reward: np.ndarray | None = field(default=None, repr=False)  # tabular only, per hidden state


@dataclass(frozen=True)
class Accumulation:
    """Plume fallout: mean increment `rate` (fraction of capacity), sd = sd_fraction × rate;
    increments beyond `support_sd` standard deviations of the mean have probability 0."""

    rate: float
    sd_fraction: float
    kernel: KernelShape
    support_sd: float = 12.0


@dataclass(frozen=True)
class Reward:
    """The paper's reward: −λ for a wrong declaration, −τλ for a correct abiotic one, a running
    cost −(1−λ)·s/V per instrument use and accumulation, a large penalty for infeasible uses."""

    lam: float
    tau: float
    running_cost: RunningCost
    infeasible_penalty: float


@dataclass(frozen=True)
class Choices:
    """Modelling choices the paper leaves open (each an explicit key in the file)."""

    discretisation: Discretisation = Discretisation.POINT
    informative: Informative = Informative.FEASIBLE
    declaration: DeclarationEffect = DeclarationEffect.TERMINAL
    zero_likelihood: ZeroLikelihood = ZeroLikelihood.KEEP_BELIEF
    conops: ConopsVariant = ConopsVariant.ALGORITHM1


@dataclass(frozen=True)
class Mission:
    name: str
    description: str
    kind: MissionKind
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
    uncertainty: Uncertainty | None = field(default=None, repr=False)  # the [uncertainty] table
    rules: Rules = field(default_factory=Rules)  # flight rules (`[rules]`): empty if absent
    resources: Resources = field(default_factory=Resources)  # `[resources]`: empty if absent

    @property
    def n_volumes(self) -> int:
        return self.capacity + 1

    @property
    def counter_levels(self) -> int:
        """Levels of the outcome counter in the observed state (`lifedet.rules.counter_in_state`;
        1: none)."""
        from lifedet.rules import counter_in_state

        if self.kind != "bayesnet" or not self.rules.min_outcomes:
            return 1
        return counter_in_state(self.rules, tuple(d.name for d in self.declarations),
                                np.array([d.declares for d in self.declarations]), float(self.prior[1]))

    @property
    def n_states(self) -> int:
        """Observed states: volume levels × energy levels × ages × counter levels
        (`lifedet.observed`)."""
        e, g = self.resources.energy, self.resources.sample_age
        return self.n_volumes * (e.levels if e else 1) * (g.levels if g else 1) * self.counter_levels

    def with_overrides(self, *, lam: float | None = None, accumulation_rate: float | None = None,
                       tau: float | None = None, degradation: float | None = None) -> "Mission":
        """The effective mission after overrides, written into the TOML text itself (comments
        kept), then validated like the file: an out-of-range value fails naming its key."""
        text = self.text
        for section, key, value in (("reward", "lambda", lam), ("reward", "tau", tau),
                                    ("accumulation", "rate", accumulation_rate),
                                    ("resources.energy", "degradation", degradation)):
            if value is None:
                continue
            if self.kind != "bayesnet":
                raise MissionError(self.source, f"{section}.{key}", "only bayesnet missions have "
                                   f"it; this one is {self.kind}")
            if section == "resources.energy" and self.resources.energy is None:
                raise MissionError(self.source, f"{section}.{key}", "needs a [resources.energy] "
                                   "table; this mission has none")
            text = set_value(text, tuple(section.split(".")), key, float(value))
        return loads(text, source=self.source)

    def with_rules(self, rules: Rules, origin: str = "") -> "Mission":
        """The mission with its `[rules]` table replaced by `rules` (written into the TOML text,
        so a policy embeds them; `origin` becomes the table's comment), validated like a file."""
        from lifedet.tomlsource import set_table

        text = set_table(self.text, "rules", rules.as_dict(), comment=origin)
        if not rules:
            import tomlkit

            doc = tomlkit.parse(text)
            del doc["rules"]
            text = tomlkit.dumps(doc)
        return loads(text, source=self.source)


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
    from lifedet.fileio import InputFileError, read_input_text

    try:  # a regular file of at most 16 MiB (not /dev/zero, a FIFO or a directory)
        text = read_input_text(p, "mission file")
    except InputFileError as e:
        raise MissionError(str(path), "<file>", e.reason) from None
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
    r = Reader(source, text)
    kind = r.get(data, (), "kind", "str")
    if kind not in tuple(MissionKind):
        r.fail(("kind",), f"expected 'bayesnet' or 'tabular', got '{kind}'")
    version = r.get(data, (), "format_version", "int")
    if version != FORMAT_VERSION:
        r.fail(("format_version",), f"expected {FORMAT_VERSION}, got {version}")
    if kind == "bayesnet":
        return _load_bayesnet(r, data, text, source)
    return _load_tabular(r, data, text, source)


def _common(r: Reader, data: dict) -> tuple[str, str, float, Choices]:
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


def _load_bayesnet(r: Reader, data: dict, text: str, source: str) -> Mission:
    r.keys(data, (), {"format_version", "kind", "name", "discount", "chamber", "hidden", "nodes",
                      "instruments", "accumulation", "reward"}, {"description", "choices",
                                                                   "uncertainty", "rules",
                                                                   "resources"})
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

    nodes = load_nodes(r, r.get(data, (), "nodes", "table"), choices.discretisation)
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
    res = parse_resources(r, data["resources"]) if "resources" in data else Resources()
    for i, t in enumerate(inst_list):
        p = ("instruments", i)
        r.keys(t, p, {"name", "observes", "use"}, {"long_name", "energy"})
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
                                 f"got {tname(use)} {short(use)}")
        if use > capacity:
            r.fail(p + ("use",), f"expected at most the chamber capacity ({capacity}), got {use}")
        draw = t.get("energy", 0)
        if "energy" in t and res.energy is None:
            r.fail(p + ("energy",), "an instrument's energy draw needs a [resources.energy] table")
        if res.energy is not None:
            if "energy" not in t:
                r.fail(p + ("energy",), "expected the energy units one run draws (required with "
                                        "[resources.energy])")
            if isinstance(draw, bool) or not isinstance(draw, int) or \
                    not 0 <= draw <= res.energy.capacity:
                r.fail(p + ("energy",), f"expected an integer in [0, {res.energy.capacity}] "
                                        f"(the battery capacity), got {tname(draw)} {short(draw)}")
        instruments.append(Instrument(name=iname, long_name=r.get(t, p, "long_name", "str", iname),
                                      use=int(use), observes=tuple(obs), energy=int(draw)))

    acc = r.get(data, (), "accumulation", "table")
    r.keys(acc, ("accumulation",), {"rate"}, {"sd_fraction", "kernel", "support_sd"})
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
    support = r.get(acc, ("accumulation",), "support_sd", "number", 12.0)
    if not 1.0 <= support <= 30.0:
        r.fail(("accumulation", "support_sd"), "expected a number of standard deviations in "
                                               f"[1, 30], got {support}")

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

    uncertainty = None
    if "uncertainty" in data:  # how far each CPD may be off (not part of the model)
        uncertainty = parse_uncertainty(r, data["uncertainty"], nodes)

    hidden_states = hn.states
    decls = tuple(Declaration(name=f"declare-{s}", declares=k) for k, s in enumerate(hidden_states))
    return Mission(name=name, description=desc, kind=MissionKind.BAYESNET, source=source, text=text,
                   capacity=capacity, volume_unit=unit, hidden_states=hidden_states,
                   hidden_node=hidden_node, prior=prior, nodes=nodes,
                   instruments=tuple(instruments), declarations=decls,
                   accumulation=Accumulation(rate=rate, sd_fraction=sdf, kernel=kernel,
                                             support_sd=support),
                   reward=reward, discount=discount, choices=choices, uncertainty=uncertainty,
                   rules=_rules(r, data, decls, hidden_states), resources=res)


def _check_ancestry(r: Reader, nodes: dict[str, Node], hidden: str) -> None:
    """Every root other than the hidden node would be an unconditioned input; allowed, but every
    node must have the hidden node as an ancestor or it carries no information."""
    for n in nodes.values():
        if not n.parents and n.name != hidden:
            r.fail(("nodes", n.name, "parents"), f"every node other than the hidden node "
                                                 f"'{hidden}' must have parents")


def _load_tabular(r: Reader, data: dict, text: str, source: str) -> Mission:
    r.keys(data, (), {"format_version", "kind", "name", "discount", "hidden_states", "prior",
                      "actions"}, {"description", "choices", "rules"})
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
            lik = read_nested(r, t["likelihood"], p + ("likelihood",), (ny, len(outs)))
            check_rows(r, lik, p + ("likelihood",))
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
    return Mission(name=name, description=desc, kind=MissionKind.TABULAR, source=source, text=text,
                   capacity=0, volume_unit="", hidden_states=tuple(hs), hidden_node=None,
                   prior=prior, nodes={}, instruments=tuple(instruments),
                   declarations=tuple(decls), accumulation=None, reward=None,
                   discount=discount, choices=choices, rules=_rules(r, data, decls, tuple(hs)))


def _rules(r: Reader, data: dict, decls, classes: tuple[str, ...]) -> Rules:
    """The `[rules]` table (`lifedet.rules`), validated against the mission's declarations."""
    if "rules" not in data:
        return Rules()
    names = Names(declarations={d.name: d.declares for d in decls}, classes=classes)
    return parse_rules(data["rules"], names, r.fail)
