"""`robust_to`: re-check listed properties with the same policy in a changed environment (another
mission, another accumulation rate, or another RTG degradation)."""
from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from lifedet.errors import InputError
from verify.subject import Subject
from verify.verdict import Status, Verdict


def changed_environment(s: Subject, prop) -> tuple[Any, Any, str]:
    """(mission, model, description) of the environment a `robust_to` property names (shared
    with the Storm export, `verify.storm`)."""
    from lifedet import mission as M
    from lifedet.model import build_model

    params = prop.params
    if s.mission is None:
        raise InputError(f"{prop.source}: property '{prop.id}': robust_to needs the mission")
    if "mission" in params:
        path = params["mission"]
        mission = M.load(path)
        change = f"mission {path}"
    elif "degradation" in params:
        if s.mission.resources.energy is None:
            raise InputError(f"{prop.source}: property '{prop.id}': degradation needs a mission "
                             f"with [resources.energy]")
        mission = s.mission.with_overrides(degradation=float(params["degradation"]))
        change = f"RTG degradation {params['degradation']:g}"
    else:
        mission = s.mission.with_overrides(accumulation_rate=float(params["accumulation_rate"]))
        change = f"accumulation rate {params['accumulation_rate']:g}"
    model = build_model(mission, likelihoods=None if "mission" in params else s.model.likelihoods)
    return mission, model, change


def check_robust_to(s: Subject, prop, siblings: Mapping[str, Any] | None = None) -> Verdict:
    """Re-check the listed properties with the same policy against a changed environment."""
    params = prop.params
    mission, model, change = changed_environment(s, prop)
    s.policy.check_model(model, f"{prop.source}: property '{prop.id}'")
    sub = s.with_model(model, mission)
    out, worst = [], Status.PROVED
    for pid in params["properties"]:
        q = (siblings or {}).get(pid)
        if q is None:
            raise InputError(f"{prop.source}: property '{prop.id}': key 'properties': unknown id '{pid}'")
        from verify.properties import KINDS

        v = KINDS[q.kind].check(sub, q, siblings)
        out.append({"id": pid, "kind": q.kind, "scope": q.scope.value, **v.as_dict()})
        worst = max(worst, v.status)
    reason = f"under {change}: " + ", ".join(f"{o['id']} {o['status']}" for o in out)
    return Verdict(worst, reason, evidence={"environment": change, "fingerprint": model.fingerprint,
                                            "verdicts": out}, engine="re-check")


def validate_robust_to(params: dict[str, Any], folder: Path, fail: Callable[[str, str], None]) -> None:
    """Exactly one changed environment; a mission path relative to the spec's folder."""
    if sum(k in params for k in ("accumulation_rate", "degradation", "mission")) != 1:
        fail("accumulation_rate", "robust_to needs exactly one of accumulation_rate, "
                                  "degradation, mission")
    if "degradation" in params and not 0 <= params["degradation"] <= 1:
        fail("degradation", "expected a fraction of the RTG output in [0, 1]")
    if "accumulation_rate" in params and not 0 < params["accumulation_rate"] <= 1:
        fail("accumulation_rate", "expected a fraction of capacity in (0, 1]")
    if "mission" in params:
        mp = Path(params["mission"])
        if not mp.is_absolute() and (folder / mp).exists():
            params["mission"] = str(folder / mp)


def references_robust_to(prop, byid: dict[str, Any], fail: Callable[[str, str], None]) -> None:
    """Every listed property exists and is not itself a robust_to property."""
    for r in prop.params["properties"]:
        if r not in byid:
            fail("properties", f"unknown property id '{r}'")
        if byid[r].kind == prop.kind:
            fail("properties", f"'{r}' is itself a robust_to property")
