"""Experiments: a TOML spec of env x variant x surrogate x override x seed, run on Ray,
reported as markdown + PNGs.

    python -m tfms3.experiments run SPEC.toml [--address ADDR] [--num-cpus N] [--out DIR]
    python -m tfms3.experiments status SPEC.toml [--out DIR]
    python -m tfms3.experiments report RUNDIR [--out DIR]
    python -m tfms3.experiments archive SPEC.toml [--out DIR]   # finished trials into git

See :mod:`tfms3.experiments.spec` for the spec, :mod:`.runner` for how trials run and
resume, :mod:`.report` for the analyses, :mod:`.archive` for how a grid continues on another machine.
"""

from .spec import Spec, SpecError, Trial, load_spec, parse_spec

__all__ = ["Spec", "SpecError", "Trial", "load_spec", "parse_spec"]
