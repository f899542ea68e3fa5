"""`lifedet model`: describe the model compiled from a mission file."""
from __future__ import annotations

import argparse
import sys

from lifedet import jsonsafe
from lifedet.cli.common import add_mission, output_arg
from lifedet.errors import ExitCode, InputError

NAME = "model"
ORDER = 10


def register(sub) -> None:
    p = sub.add_parser(NAME, help="describe the model compiled from a mission file")
    add_mission(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    output_arg(p, "--plot-cpds", metavar="FILE", help="draw every CPD to FILE (.svg or .png)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lifedet import mission as M
    from lifedet.model import build_model

    mission = M.load(args.mission)
    if args.plot_cpds:
        from lifedet.figures import check_figure_path, plot_cpds

        check_figure_path(args.plot_cpds)
        if mission.kind != "bayesnet":
            raise InputError(f"{mission.source}: --plot-cpds needs a bayesnet mission")
        plot_cpds(mission, args.plot_cpds)
        print(f"wrote {args.plot_cpds}", file=sys.stderr)
    model = build_model(mission)
    summary = model_summary(mission, model)
    if args.json:
        print(jsonsafe.dumps(summary, indent=2))
    else:
        print(format_model_summary(summary))
    return ExitCode.OK


def model_summary(mission, model) -> dict:
    """Everything `lifedet model` reports, as JSON-ready data."""
    import numpy as np

    from lifedet.model import ActionKind

    insts = []
    for a in model.instruments:
        lik = model.obs[a]
        nz = lik > 0
        insts.append({
            "action": int(a), "name": model.action_names[a],
            "long_name": mission.instruments[a].long_name,
            "observes": list(model.obs_nodes[a]), "use": int(model.use[a]),
            "outcomes": int(lik.shape[0]),
            "support": {**{s: int(nz[:, k].sum()) for k, s in enumerate(model.hidden_states)},
                        "union": int(nz.any(axis=1).sum())},
            "informative_volumes": int(model.informative[a].sum()),
        })
    out = {
        "mission": mission.name, "source": mission.source, "kind": mission.kind,
        "description": mission.description, "fingerprint": model.fingerprint,
        "n_volumes": model.n_volumes, "n_actions": model.n_actions, "n_hidden": model.n_hidden,
        "hidden_states": list(model.hidden_states), "prior": model.prior.tolist(),
        "discount": model.discount, "declaration": model.declaration,
        "actions": [{"index": a, "name": n, "kind": ActionKind(int(model.kind[a])).name.lower(),
                     "use": int(model.use[a])} for a, n in enumerate(model.action_names)],
        "instruments": insts,
        "choices": vars(mission.choices).copy(),
    }
    if mission.kind == "bayesnet":
        out["capacity"] = mission.capacity
        out["volume_unit"] = mission.volume_unit
        out["nodes"] = [{"name": n.name, "meaning": n.meaning, "parents": list(n.parents),
                         "cardinality": n.card, "cpd_form": n.form}
                        for n in mission.nodes.values()]
        acc = mission.accumulation
        nxt, p = model.acc_kernel.row(0)
        row = np.zeros(int(nxt[-1]) + 1)
        row[nxt] = p  # the dense row from the empty chamber, up to its last positive entry
        out["accumulation"] = {
            "rate": acc.rate, "sd_fraction": acc.sd_fraction, "kernel": acc.kernel,
            "mean_units": acc.rate * mission.capacity,
            "sd_units": acc.sd_fraction * acc.rate * mission.capacity,
            "increment_probabilities_from_empty": [float(v) for v in row[: int(np.max(np.nonzero(row > 1e-6)[0])) + 1]],
            "expected_increment_from_empty": model.acc_kernel.dot(0, np.arange(model.n_volumes)),
        }
        rw = mission.reward
        out["reward"] = {"lambda": rw.lam, "tau": rw.tau, "running_cost": rw.running_cost,
                         "infeasible_penalty": rw.infeasible_penalty}
    return out


def format_model_summary(s: dict) -> str:
    lines = [f"mission      {s['mission']}  ({s['source']})", f"             {s['description']}",
             f"fingerprint  {s['fingerprint']}",
             f"size         {s['n_volumes']} volume levels × {s['n_hidden']} hidden classes "
             f"({', '.join(s['hidden_states'])}), {s['n_actions']} actions, discount {s['discount']}",
             "prior        " + ", ".join(f"{h} {p:g}" for h, p in zip(s["hidden_states"], s["prior"]))]
    if "nodes" in s:
        lines += ["", "nodes"]
        for n in s["nodes"]:
            par = ", ".join(n["parents"]) or "-"
            lines.append(f"  {n['name']:<4} {n['cardinality']:>3} values  parents {par:<8} {n['meaning']}")
    lines += ["", "actions"]
    insts = {i["action"]: i for i in s["instruments"]}
    hs = s["hidden_states"]
    for a in s["actions"]:
        if a["index"] in insts:
            i = insts[a["index"]]
            sup = " / ".join(str(i["support"][h]) for h in hs) + f" (union {i['support']['union']})"
            obs = ",".join(i["observes"])
            lines.append(f"  {a['index']}  {a['name']:<16} use {i['use']:>3}  observes {obs:<14} "
                         f"{i['outcomes']:>5} outcomes, support {sup}")
        else:
            lines.append(f"  {a['index']}  {a['name']:<16} {a['kind']}")
    if "accumulation" in s:
        acc = s["accumulation"]
        probs = " ".join(f"{p:.4f}" for p in acc["increment_probabilities_from_empty"])
        lines += ["", f"accumulation {acc['kernel']}: mean {acc['mean_units']:g} units, sd "
                      f"{acc['sd_units']:g} (rate {acc['rate']:g} of capacity)",
                  f"  P(increment = 0, 1, ... | empty chamber) = {probs}",
                  f"  E[increment | empty] = {acc['expected_increment_from_empty']:.4f}"]
        rw = s["reward"]
        lines.append(f"reward       lambda {rw['lambda']:g}, tau {rw['tau']:g}, running cost "
                     f"{rw['running_cost']}, infeasible {rw['infeasible_penalty']:g}")
    ch = s["choices"]
    lines.append("choices      " + ", ".join(f"{k}={v}" for k, v in ch.items()))
    return "\n".join(lines)
