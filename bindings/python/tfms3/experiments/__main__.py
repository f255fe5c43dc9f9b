"""Command line of tfms3.experiments (``python -m tfms3.experiments -h``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

from ..errors import LibraryError
from .spec import SpecError, load_spec


def _root(spec, out: Optional[Path]) -> Path:
    if out:
        return out
    from .runner import REPO

    base = REPO / "runs" if (REPO / "Cargo.toml").is_file() else Path("runs")
    return base / spec.name


def _live(d: Path) -> bool:
    """A trial whose status says running and whose host wrote progress in the last 5 minutes
    (a driver killed with -9 leaves a stale "running")."""
    import json
    import time

    try:
        st = json.loads((d / "status.json").read_text()).get("state")
        return st == "running" and time.time() - (d / "host.log").stat().st_mtime < 300
    except (OSError, ValueError):
        return False


def _report_archived(spec, out: Optional[Path], title: Optional[str]) -> Path:
    """The report of a grid's archived trials (``<spec folder>/trials``), unpacked into a
    temporary run folder: a fresh clone rebuilds the committed report without running a trial
    or touching runs/. The trials are checked as ``run`` checks them (one build, the spec's
    configuration, no hostile archive)."""
    import shutil
    import tempfile

    from .archive import archive_dir, restore
    from .report import write_report

    arch = archive_dir(spec)
    if arch is None or not any(arch.glob("*.tar.xz")):
        raise FileNotFoundError(f"{spec.path}: no archived trials in {arch} (run `archive SPEC` after a run)")
    with tempfile.TemporaryDirectory(prefix=f"tfms3-report-{spec.name}-") as tmp:
        root = Path(tmp) / spec.name
        root.mkdir()
        # The archive's own BUILD.txt as the "host": the archived trials are one build by
        # construction, and nothing runs here.
        got = restore(spec, root, host_build=arch / "BUILD.txt")
        shutil.copyfile(spec.path, root / "spec.toml")
        print(f"{spec.name}: {len(got)} archived trial(s) of {len(spec.trials)} unpacked", file=sys.stderr)
        reference = None
        if spec.td3_reference is not None:
            # The longer grid's td3, from its own archives (its own build: a grid is one
            # program, and the report checks that its trials continue this grid's td3).
            ref = load_spec(spec.td3_reference, check=False, follow_reference=False)
            ref_arch = archive_dir(ref)
            ref_root = None
            if ref_arch is not None and any(ref_arch.glob("*.tar.xz")):
                ref_root = Path(tmp) / "reference" / ref.name
                ref_root.mkdir(parents=True)
                n = len(restore(ref, ref_root, host_build=ref_arch / "BUILD.txt",
                                trials=[t for t in ref.trials if t.variant == "td3"]))
                print(f"{ref.name} (td3 reference): {n} archived td3 trial(s) unpacked", file=sys.stderr)
            reference = (ref.name, ref_root)
        return write_report(root, Path(out) if out else Path(spec.path).resolve().parent, title or spec.name,
                            td3_reference=reference)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tfms3.experiments",
                                description="Run a TFM-S3 experiment grid on Ray and report it.")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run (or resume) every trial of SPEC that is not finished; several SPECs "
                                   "run one after another")
    r.add_argument("spec", type=Path, nargs="+")
    r.add_argument("--out", type=Path, default=None, help="run folder (default runs/<spec name>; one SPEC only)")
    r.add_argument("--address", default=None,
                   help="join this Ray cluster (e.g. auto or ray://host:10001); default: a local Ray instance")
    r.add_argument("--num-cpus", type=int, default=None,
                   help="CPUs of the local Ray instance = trials at once (default: all cores)")
    r.add_argument("--host", default=None, help="tfms3-mujoco binary (default build/tfms3-mujoco, $TFMS3_MUJOCO, PATH)")
    r.add_argument("--assets", default=None, help="gymnasium MuJoCo XML folder (default build/assets)")
    r.add_argument("--progress-every", type=float, default=60.0, help="seconds between progress lines (60)")
    r.add_argument("--only", action="append", default=[], help="run only trials whose name contains this (repeatable)")
    r.add_argument("--dry-run", action="store_true", help="list the trials and their state, run nothing")
    r.add_argument("--no-restore", action="store_true",
                   help="do not unpack the finished trials archived in the spec's trials/ folder")
    ar = sub.add_parser("archive", help="pack the finished trials of SPEC's run folder into the spec's trials/ "
                                        "folder (small files only, for git), so a new machine skips them")
    ar.add_argument("spec", type=Path, nargs="+")
    ar.add_argument("--out", type=Path, default=None, help="run folder (default runs/<spec name>; one SPEC only)")
    s = sub.add_parser("status", help="list the trials of SPEC and their state (archived: finished on "
                                      "another machine, kept in the spec's trials/ folder)")
    s.add_argument("spec", type=Path, nargs="+")
    s.add_argument("--out", type=Path, default=None)
    rep = sub.add_parser("report", help="write report.md and figures for a run folder, or for a SPEC's archived "
                                        "trials (its trials/ folder: the committed report, rebuilt from git)")
    rep.add_argument("rundir", type=Path, metavar="RUNDIR|SPEC")
    rep.add_argument("--out", type=Path, default=None,
                     help="output folder (default: RUNDIR; for a SPEC, the spec's folder)")
    rep.add_argument("--title", default=None)
    t1 = sub.add_parser("table1", help="one Table I across several grids (their archived trials), with the "
                                        "paper's beside ours and the verdict per environment")
    t1.add_argument("spec", type=Path, nargs="+")
    t1.add_argument("--out", type=Path, required=True, help="the markdown file to write")
    a = p.parse_args(argv)
    try:
        if a.cmd == "table1":
            from .table1 import write_table1

            print(write_table1([load_spec(s) for s in a.spec], a.out))
            return 0
        if a.cmd == "report":
            from .report import write_report

            if a.rundir.suffix == ".toml":
                print(_report_archived(load_spec(a.rundir), a.out, a.title))
            else:
                print(write_report(a.rundir, a.out, a.title))
            return 0
        paths = a.spec if isinstance(a.spec, list) else [a.spec]
        if a.out and len(paths) > 1:
            raise ValueError("--out names the run folder of one spec; give one SPEC, or leave --out out")
        # Every spec is loaded (and its configs checked) before the first trial starts.
        specs = [load_spec(p) for p in paths]
        if a.cmd == "archive":
            from .archive import archive_dir, pack

            for spec in specs:
                root = _root(spec, a.out).resolve()
                got = pack(spec, root)
                print(f"{spec.name}: {len(got)} trial(s) archived into {archive_dir(spec)}"
                      + (f" ({', '.join(got)})" if got else ""))
            return 0
        if a.cmd == "status" or getattr(a, "dry_run", False):
            from .archive import archive_dir
            from .runner import progress_line, trial_status

            for spec in specs:
                root = _root(spec, a.out).resolve()
                arch = archive_dir(spec)
                for t in spec.trials:
                    st = trial_status(root, t)
                    if st != "done" and arch is not None and (arch / f"{t.name}.tar.xz").is_file():
                        st = "archived"

                    if st == "resume" and _live(root / t.name):
                        st = "running"
                    line = progress_line(root, t) if st in ("resume", "failed", "running") else f"  {t.name}"
                    print(f"{st:<7}{line[1:] if line.startswith('  ') else line}")
            return 0
        from .runner import run_spec

        failed = 0
        for spec in specs:
            failed += run_spec(spec, _root(spec, a.out), address=a.address, num_cpus=a.num_cpus,
                               host=a.host, assets=a.assets, progress_every=a.progress_every, only=a.only,
                               restore=not a.no_restore)
        if failed:
            print(f"tfms3.experiments: {failed} trial(s) failed; their host.log says why. "
                  "Run the same command again to retry them.", file=sys.stderr)
            return 1
        return 0
    except (SpecError, FileNotFoundError, ValueError, LibraryError) as e:
        # LibraryError: a spec's configs are checked through libtfms3, so a checkout without
        # the built library fails here, with the error's own hint (make lib, or TFMS3_LIB).
        print(f"tfms3.experiments: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tfms3.experiments: interrupted; running trials checkpoint on SIGTERM, run again to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
