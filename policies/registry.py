"""Policy specs: one name → one policy for an env, for every command that runs policies (``eval.compare``,
``eval.paper``, plug-in modules).

A spec is

* a baseline the env declares (``env.unwrapped.baselines``; RusCardiac-v0: ``isc_admittance``, ``admittance``,
  ``none``, ``random``) → :func:`policies.baselines.make_baseline`;
* ``zoo:ALGO`` → the shipped agent ``f"{env_id}/{ALGO}"`` (:func:`policies.zoo.load`);
* ``scripted:NAME`` → a hand-written law of the env's features beyond the papers' (:mod:`policies.scripted`;
  RusForensic-v0: ``fan_sweep``);
* a path to an SB3 ``.zip`` (:func:`policies.zoo.load_file`);
* a name registered with :func:`register_policy` (tests, plug-in modules given to ``--gym-packages``).

Models trained with ``VecNormalize`` see normalised observations (:mod:`policies.normalize`).

A baseline can declare env constructor arguments of its own (``Baseline.env_kwargs``):
:func:`policy_env_kwargs` gives the env kwargs a spec's episodes run with — the baseline's over the user's
(the baseline wins a key both set, with a warning) — so that evaluation builds that policy's envs with them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from rus_gym.errors import UnknownNameError

from .baselines import baseline_env_kwargs, baseline_names, env_class, merged_env_kwargs
from .normalize import with_obs_normalisation

__all__ = [
    "PolicyFactory",
    "is_path_spec",
    "parse_policies",
    "policy_env_kwargs",
    "policy_label",
    "register_policy",
    "resolve_policy",
    "suite_baseline_names",
    "unregister_policy",
]

PolicyFactory = Callable[[Any], Any]
"""``factory(env) -> policy`` (anything with SB3's ``predict``)."""
_REGISTERED: dict[str, PolicyFactory] = {}


def suite_baseline_names() -> list[str]:
    """The baselines the suite's registered envs declare (reserved: a registered name must not shadow one)."""
    import importlib

    import rus_gym

    names: list[str] = []
    for spec in rus_gym.ENVIRONMENTS:
        module, _, cls = spec["entry_point"].partition(":")
        names += baseline_names(getattr(importlib.import_module(module), cls))
    return sorted(set(names))


def register_policy(name: str, factory: PolicyFactory) -> None:
    """Make ``name`` a policy spec: ``factory(env)`` builds the policy (tests, plug-in modules)."""
    reserved = suite_baseline_names()
    if not name or "," in name or name.startswith(("zoo:", "scripted:")) or is_path_spec(name) or name in reserved:
        raise ValueError(
            f"name={name!r} cannot be registered; allowed: a non-empty name without ',' or '/' that is neither "
            f"'zoo:…', 'scripted:…', a .zip path, nor a baseline of the suite ({', '.join(reserved)})"
        )
    _REGISTERED[name] = factory


def unregister_policy(name: str) -> None:
    """Remove a name added by :func:`register_policy` (no error if absent)."""
    _REGISTERED.pop(name, None)


def is_path_spec(spec: str) -> bool:
    """A model file's path (not ``zoo:ALGO/VARIANT`` or ``scripted:NAME``, which may hold a '/')."""
    if spec.startswith(("zoo:", "scripted:")):
        return False
    return spec.endswith(".zip") or "/" in spec or "\\" in spec


def resolve_policy(
    spec: str,
    env: Any,
    env_id: str,
    factories: Mapping[str, PolicyFactory] | None = None,
    *,
    seed: int = 0,
) -> Any:
    """The policy named by ``spec`` for ``env`` (see the module docstring for the allowed forms).

    ``factories`` adds names for this call only. ``seed`` seeds the baselines' own generator (``random``).
    Raises :class:`UnknownNameError` listing the allowed forms for an unknown spec, ``FileNotFoundError``
    for a missing ``.zip``.
    """
    table = {**_REGISTERED, **(factories or {})}
    if spec in table:
        return table[spec](env)
    baselines = baseline_names(env)
    if spec in baselines:
        from policies import baselines as _baselines  # looked up at call time: tests replace make_baseline

        return _baselines.make_baseline(spec, env, seed=seed)
    if spec.startswith("zoo:") and len(spec) > 4:
        from policies import zoo

        return with_obs_normalisation(zoo.load(f"{env_id}/{spec[4:]}", env=env))
    if spec.startswith("scripted:") and len(spec) > 9:
        from policies.scripted import make_scripted

        return make_scripted(spec[9:], env, env_id)
    if is_path_spec(spec):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"policies={spec!r}: no such model file; allowed: an existing SB3 .zip")
        from policies import zoo

        return with_obs_normalisation(zoo.load_file(path, env_id, env=env))
    from policies.scripted import scripted_names

    scripted = [f"scripted:{n}" for n in scripted_names(env_id)]
    raise UnknownNameError("policies", spec, [*baselines, *sorted(table), *scripted, "zoo:<algo>", "<path>.zip"])


def policy_env_kwargs(
    spec: Any,
    env_id: str,
    env_kwargs: Mapping[str, Any] | None = None,
    factories: Mapping[str, PolicyFactory] | None = None,
    *,
    name: str | None = None,
) -> dict[str, Any]:
    """The env kwargs the episodes of policy ``spec`` run with: ``env_kwargs`` (the user's), with the env's
    baseline's own ``env_kwargs`` merged over them when ``spec`` names one of ``env_id``'s baselines (the
    baseline wins a shared key: :func:`policies.baselines.merged_env_kwargs`). A registered name (which
    :func:`resolve_policy` looks up first), a model or a policy object runs with ``env_kwargs`` as given."""
    user = dict(env_kwargs or {})
    if not isinstance(spec, str) or spec in {**_REGISTERED, **(factories or {})}:
        return user
    cls = env_class(env_id)
    if not isinstance(cls, type) or spec not in baseline_names(cls):
        return user
    return merged_env_kwargs(user, baseline_env_kwargs(cls, spec), policy=name or spec)


def policy_label(spec: str) -> str:
    """The name a policy has in a report: the spec, or the file stem for a model path."""
    return Path(spec).stem if is_path_spec(spec) else spec


def parse_policies(arg: str) -> list[str]:
    """``"a,b,c"`` → ``["a", "b", "c"]``; rejects empty lists and duplicate report names."""
    specs = [s.strip() for s in arg.split(",") if s.strip()]
    if not specs:
        raise ValueError(f"policies={arg!r} is empty; allowed: a comma-separated list of policy specs")
    labels = [policy_label(s) for s in specs]
    dup = sorted({lab for lab in labels if labels.count(lab) > 1})
    if dup:
        raise ValueError(f"policies={arg!r} names {', '.join(dup)} twice; allowed: each policy once")
    return specs
