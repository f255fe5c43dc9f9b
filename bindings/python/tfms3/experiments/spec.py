"""Experiment specs: a TOML file that names a grid, expanded into trials.

A spec is the product env x variant x surrogate x override x seed, with one budget::

    name = "halfcheetah"                  # runs/<name>/ unless --out
    envs = ["HalfCheetah-v5"]
    seeds = [0, 1, 2, 3, 4]
    surrogates = ["gp", "tabpfn"]         # for the variants that screen (tfms3, oneshot)
    td3_reference = "../hc-1m/spec.toml"  # optional: a grid whose td3 runs longer; the report
                                          # compares against its archived td3 trials at equal
                                          # interactions beyond this grid's td3

    [budget]                              # tfms3-mujoco's run arguments
    steps = 300000
    eval_every = 10000
    eval_episodes = 10
    checkpoint_every = 25000

    [set]                                 # config keys of every trial (tfms3 config-keys)
    search_start = 100000
    search_period = 10000

    [screening_set]                       # keys only for the variants that screen (tfms3,
    diag_every = 5                        # oneshot), e.g. the pool diagnostic

    [[variants]]                          # or variants = ["td3", "tfms3"]
    name = "oneshot-16+1"                 # the trial-name part; default = variant
    variant = "oneshot"
    surrogates = ["tabpfn"]               # optional: this variant's own surrogate list
    set = { context_size = 16, inner_iters = 1 }

    [[overrides]]                         # optional last axis; default one empty override
    name = "ep2"
    set = { episodes_per_candidate = 2 }

td3 and random use no surrogate: they are expanded once, whatever ``surrogates`` says. The
config is checked through the library (``tfms3_config_set``) when the spec is loaded, so a
key or value that cannot work fails before the first trial starts, not hours later.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = ["Trial", "Spec", "SpecError", "load_spec", "parse_spec", "ENVS", "SCREENING_VARIANTS"]

#: The tasks the C host (tfms3-mujoco) implements.
ENVS = ("HalfCheetah-v5", "Ant-v5", "Humanoid-v5")
VARIANTS = ("td3", "tfms3", "oneshot", "random")
#: Variants whose rounds consult a surrogate (the others are expanded once).
SCREENING_VARIANTS = ("tfms3", "oneshot")
SURROGATES = ("tabpfn", "pfn", "gp")
BUDGET_KEYS = {"steps": 1_000_000, "eval_every": 10_000, "eval_episodes": 10, "checkpoint_every": 25_000}
# Keys the driver sets through the host's own flags (one source of truth per value).
RESERVED_KEYS = {"seed", "variant", "surrogate"}


class SpecError(ValueError):
    """A spec that cannot be run (names the file and the entry)."""


@dataclass(frozen=True)
class Trial:
    """One run: a tfms3-mujoco process in ``<root>/<name>/``."""

    name: str
    env: str
    variant_name: str
    variant: str
    surrogate: Optional[str]
    override: str
    seed: int
    steps: int
    eval_every: int
    eval_episodes: int
    checkpoint_every: int
    #: Config keys (text values): the spec's ``set``, ``screening_set`` (variants that screen),
    #: the variant's and the override's, later ones winning.
    sets: Dict[str, str] = field(default_factory=dict)

    @property
    def group(self) -> str:
        """The label shared by the seeds of one cell of the grid."""
        parts = [self.variant_name]
        if self.surrogate:
            parts.append(self.surrogate)
        if self.override != "base":
            parts.append(self.override)
        return " / ".join(parts)

    def to_json(self) -> Dict[str, Any]:
        return {
            "name": self.name, "env": self.env, "variant_name": self.variant_name, "variant": self.variant,
            "surrogate": self.surrogate, "override": self.override, "seed": self.seed, "steps": self.steps,
            "eval_every": self.eval_every, "eval_episodes": self.eval_episodes,
            "checkpoint_every": self.checkpoint_every, "sets": dict(self.sets), "group": self.group,
        }

    def host_args(self) -> List[str]:
        """tfms3-mujoco's arguments (without --out / --resume / --assets)."""
        a = ["--env", self.env, "--variant", self.variant, "--steps", str(self.steps), "--seed", str(self.seed),
             "--eval-every", str(self.eval_every), "--eval-episodes", str(self.eval_episodes),
             "--checkpoint-every", str(self.checkpoint_every)]
        if self.surrogate:
            a += ["--surrogate", self.surrogate]
        for k, v in self.sets.items():
            a += ["--set", f"{k}={v}"]
        return a


@dataclass(frozen=True)
class Spec:
    name: str
    path: Optional[Path]
    trials: List[Trial]
    raw: Dict[str, Any]
    #: Another spec whose td3 trials run longer than this grid's (``td3_reference``, relative to
    #: this spec's folder): the report's td3 reference at equal total interactions beyond this
    #: grid's td3 (the searching groups' rollouts take their interactions far past it).
    td3_reference: Optional[Path] = None


def _text(key: str, value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return ",".join(_text(key, v) for v in value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (int, str)):
        return str(value)
    raise SpecError(f"set.{key}: cannot use a {type(value).__name__} as a config value")


def _sets(where: str, table: Any) -> Dict[str, str]:
    if table is None:
        return {}
    if not isinstance(table, dict):
        raise SpecError(f"{where}: 'set' must be a table of config keys")
    out = {}
    for k, v in table.items():
        if k in RESERVED_KEYS:
            raise SpecError(f"{where}: '{k}' is set by the grid itself (envs / variants / surrogates / seeds), not in 'set'")
        out[k] = _text(k, v)
    return out


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+=-]+", "_", s).strip("_")


def _list(raw: Dict[str, Any], key: str, default: Optional[list] = None) -> list:
    v = raw.get(key, default)
    if v is None:
        raise SpecError(f"'{key}' is missing")
    if not isinstance(v, list) or not v:
        raise SpecError(f"'{key}' must be a non-empty list")
    return v


def _check_config(sets: Dict[str, str], where: str) -> None:
    """Each key and value through the library's own parser, then the whole config's validation."""
    from .. import _lib
    from ..errors import Error as TFMS3Error

    cfg = _lib.Config()
    for k, v in sets.items():
        try:
            cfg.set(k, v)
        except TFMS3Error:
            raise SpecError(f"{where}: {k} = {v!r}: {_lib.last_error() or 'rejected by tfms3_config_set'}") from None
    try:
        cfg.validate()
    except TFMS3Error as e:
        raise SpecError(f"{where}: {e}") from None


def parse_spec(raw: Dict[str, Any], path: Optional[Path] = None, check: bool = True,
               follow_reference: bool = True) -> Spec:
    """Expand a parsed TOML document into trials (see the module docstring). A ``td3_reference``
    is loaded and checked here, but not its own reference (``follow_reference``), so that two
    specs naming each other cannot loop."""
    src = str(path) if path else "spec"
    try:
        name = raw.get("name") or (path.stem if path else None)
        if not name or not isinstance(name, str):
            raise SpecError("'name' is missing")
        known = {"name", "envs", "seeds", "surrogates", "budget", "set", "screening_set", "variants", "overrides",
                 "description", "td3_reference"}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise SpecError(f"unknown top-level keys {unknown} (known: {sorted(known)})")
        envs = _list(raw, "envs")
        for e in envs:
            if e not in ENVS:
                raise SpecError(f"envs: '{e}' is not one of {', '.join(ENVS)}")
        seeds = _list(raw, "seeds")
        if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds) or len(set(seeds)) != len(seeds):
            raise SpecError("seeds: must be distinct non-negative integers")
        surrogates = _list(raw, "surrogates", ["tabpfn"])
        budget = dict(BUDGET_KEYS)
        for k, v in (raw.get("budget") or {}).items():
            if k not in BUDGET_KEYS:
                raise SpecError(f"budget.{k}: unknown (known: {', '.join(BUDGET_KEYS)})")
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if k == "eval_every" else 1):
                raise SpecError(f"budget.{k}: must be a positive integer, got {v!r}")
            budget[k] = v
        common = _sets("set", raw.get("set"))
        screening = _sets("screening_set", raw.get("screening_set"))
        variants = []
        for i, v in enumerate(_list(raw, "variants")):
            if isinstance(v, str):
                v = {"variant": v}
            if not isinstance(v, dict) or "variant" not in v:
                raise SpecError(f"variants[{i}]: a variant name or a table with 'variant'")
            bad = sorted(set(v) - {"name", "variant", "surrogates", "set"})
            if bad:
                raise SpecError(f"variants[{i}]: unknown keys {bad}")
            if v["variant"] not in VARIANTS:
                raise SpecError(f"variants[{i}]: '{v['variant']}' is not one of {', '.join(VARIANTS)}")
            sur = v.get("surrogates", surrogates) if v["variant"] in SCREENING_VARIANTS else [None]
            for s in sur:
                if s is not None and s not in SURROGATES:
                    raise SpecError(f"variants[{i}]: surrogate '{s}' is not one of {', '.join(SURROGATES)}")
            variants.append((v.get("name", v["variant"]), v["variant"], sur, _sets(f"variants[{i}]", v.get("set"))))
        names = [v[0] for v in variants]
        if len(set(names)) != len(names):
            raise SpecError(f"variants: names must be distinct, got {names}")
        overrides = []
        for i, o in enumerate(raw.get("overrides") or [{"name": "base"}]):
            if not isinstance(o, dict) or "name" not in o:
                raise SpecError(f"overrides[{i}]: a table with 'name' (and 'set')")
            overrides.append((o["name"], _sets(f"overrides[{i}]", o.get("set"))))
        trials: List[Trial] = []
        for env in envs:
            for seed in seeds:  # seed-major: a partial grid has every cell at the first seeds
                for vname, variant, surs, vset in variants:
                    for sur in surs:
                        for oname, oset in overrides:
                            sets = {**common, **(screening if variant in SCREENING_VARIANTS else {}), **vset, **oset}
                            parts = [env.split("-")[0].lower(), vname] + ([sur] if sur else []) + \
                                ([oname] if oname != "base" else []) + [f"s{seed}"]
                            t = Trial(name=_slug("-".join(parts)), env=env, variant_name=vname, variant=variant,
                                      surrogate=sur, override=oname, seed=seed, steps=budget["steps"],
                                      eval_every=budget["eval_every"], eval_episodes=budget["eval_episodes"],
                                      checkpoint_every=budget["checkpoint_every"], sets=sets)
                            trials.append(t)
        seen = set()
        for t in trials:
            if t.name in seen:
                raise SpecError(f"two trials are both named '{t.name}' (rename a variant or an override)")
            seen.add(t.name)
        if check:
            checked = set()
            for t in trials:
                key = (t.variant, t.surrogate, tuple(sorted(t.sets.items())))
                if key not in checked:
                    checked.add(key)
                    full = {"variant": t.variant, **({"surrogate": t.surrogate} if t.surrogate else {}), **t.sets}
                    _check_config(full, f"trial {t.name}")
        td3_reference = _td3_reference(raw, path, name, envs, budget["steps"]) if follow_reference else None
        return Spec(name=name, path=path, trials=trials, raw=raw, td3_reference=td3_reference)
    except SpecError as e:
        raise SpecError(f"{src}: {e}") from None


def _td3_reference(raw: Dict[str, Any], path: Optional[Path], name: str, envs: List[str], steps: int) -> Optional[Path]:
    """The spec that ``td3_reference`` names, checked now rather than when the report is built:
    it must exist, share an env with this grid, run td3, and run longer than this grid."""
    ref = raw.get("td3_reference")
    if ref is None:
        return None
    if not isinstance(ref, str) or not ref:
        raise SpecError("td3_reference: the path of another spec, relative to this one "
                        "(e.g. '../halfcheetah-1m/spec.toml')")
    if path is None:
        raise SpecError("td3_reference: needs a spec file (the path is relative to its folder)")
    ref_path = Path(path).parent / ref
    try:
        other = load_spec(ref_path, check=False, follow_reference=False)
    except SpecError as e:
        raise SpecError(f"td3_reference: {e}") from None
    if other.name == name:
        raise SpecError(f"td3_reference: {ref} is this grid itself")
    ref_td3 = [t for t in other.trials if t.variant == "td3" and t.env in envs]
    if not ref_td3:
        raise SpecError(f"td3_reference: {ref} has no td3 trial on {', '.join(envs)}")
    if max(t.steps for t in ref_td3) <= steps:
        raise SpecError(f"td3_reference: {ref}'s td3 runs {max(t.steps for t in ref_td3):,} steps, "
                        f"not more than this grid's {steps:,}: it adds nothing at equal interactions")
    return ref_path


def load_spec(path: Path, check: bool = True, follow_reference: bool = True) -> Spec:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec file") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    return parse_spec(raw, path, check, follow_reference)


def select(trials: Sequence[Trial], patterns: Sequence[str]) -> List[Trial]:
    """The trials whose name contains one of ``patterns`` (all when empty)."""
    if not patterns:
        return list(trials)
    return [t for t in trials if any(p in t.name for p in patterns)]
