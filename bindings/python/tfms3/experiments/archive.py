"""Finished trials kept in git, so that a grid outlives the machine it runs on.

A grid takes longer than one machine lives here (about 12 core-hours for the HalfCheetah grid,
and a run folder is lost with its machine). ``archive`` packs every finished trial of a run
folder into ``<spec folder>/trials/<trial>.tar.xz``: only the small files the report reads
(trial.json, status.json, config.json, eval.csv, progress.csv, search.jsonl, host.log), never
the checkpoint. ``run`` unpacks the archived trials it finds into the run folder first, so a
fresh machine skips them and runs only the rest.

Trials from two builds must not be mixed silently in one grid: the archive folder's
``BUILD.txt`` names the commit the archived trials ran on (the frozen host's ``BUILD.txt``,
written by scripts/run_experiment.sh), and restoring into a run folder whose host was built
from another commit is refused. scripts/run_experiment.sh builds the pinned commit in a git
worktree when that file exists, so the same command continues a grid on any machine.

The archives are checked before anything is written: regular files with the names above only
(no paths, links or devices), at most 64 MiB unpacked, and a trial.json equal to what the spec
asks for.
"""

from __future__ import annotations

import io
import json
import lzma
import os
import tarfile
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from .spec import Spec, Trial

__all__ = ["FILES", "archive_dir", "build_commit", "pack", "restore"]

#: What a finished trial keeps: everything the report reads, nothing it can rebuild.
FILES = ("trial.json", "status.json", "config.json", "eval.csv", "progress.csv", "search.jsonl", "host.log")
MAX_BYTES = 64 << 20


def archive_dir(spec: Spec) -> Optional[Path]:
    """``<spec folder>/trials`` (None for a spec that was not read from a file)."""
    return Path(spec.path).resolve().parent / "trials" if spec.path is not None else None


def build_commit(build_txt: Path) -> Optional[str]:
    """The first line of a BUILD.txt (``commit <sha>[ (+ local changes)]``), None if absent."""
    try:
        first = build_txt.read_text().splitlines()[0].strip()
    except (OSError, IndexError):
        return None
    return first if first.startswith("commit ") else None


def _done(d: Path) -> bool:
    try:
        return json.loads((d / "status.json").read_text()).get("state") == "done"
    except (OSError, ValueError):
        return False


def _tar_bytes(d: Path) -> bytes:
    """A reproducible archive of ``d``'s FILES: same files, same bytes (fixed order, times, owners),
    so re-archiving an unchanged trial changes nothing in git."""
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for name in FILES:
            p = d / name
            if not p.is_file():
                continue
            data = p.read_bytes()
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            tar.addfile(info, io.BytesIO(data))
    return lzma.compress(raw.getvalue(), preset=9 | lzma.PRESET_EXTREME)


def pack(spec: Spec, root: Path, dest: Optional[Path] = None, host_build: Optional[Path] = None) -> List[str]:
    """Archive every finished trial of ``spec`` in ``root`` into ``dest`` (default
    :func:`archive_dir`); returns the names written or rewritten. ``host_build`` is the frozen
    host's BUILD.txt (default ``root/bin/BUILD.txt``); its commit becomes ``dest/BUILD.txt``."""
    root = Path(root)
    dest = Path(dest) if dest else archive_dir(spec)
    if dest is None:
        raise ValueError("this spec was not read from a file: give the archive folder")
    commit = build_commit(Path(host_build) if host_build else root / "bin" / "BUILD.txt")
    if commit is None:
        raise ValueError(f"{root / 'bin' / 'BUILD.txt'}: no build record, so the archive could not say which "
                         "commit its trials ran on; run grids with scripts/run_experiment.sh")
    if "local changes" in commit:
        raise ValueError(f"the host was built with uncommitted changes ({commit}): trials from it cannot be "
                         "reproduced from the archive; commit first and run the grid from that commit")
    old = build_commit(dest / "BUILD.txt")
    if old is not None and old != commit:
        raise ValueError(f"{dest} holds trials of {old}, this run folder's host is {commit}: "
                         "one grid, one build (archive into another folder, or start the grid over)")
    written = []
    for t in spec.trials:
        d = root / t.name
        if not _done(d):
            continue
        data = _tar_bytes(d)
        out = dest / f"{t.name}.tar.xz"
        if out.is_file() and out.read_bytes() == data:
            continue
        dest.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(".tmp")
        tmp.write_bytes(data)
        os.replace(tmp, out)
        written.append(t.name)
    if written or old is None and any(_done(root / t.name) for t in spec.trials):
        (dest / "BUILD.txt").write_text(
            commit + "\n# the commit every archived trial here ran on (python -m tfms3.experiments archive)\n")
    return written


def _read_archive(p: Path) -> Dict[str, bytes]:
    """The members of one trial archive, checked (see the module docstring)."""
    try:
        raw = lzma.decompress(p.read_bytes(), memlimit=256 << 20)
    except (lzma.LZMAError, OSError) as e:
        raise ValueError(f"{p}: not a trial archive ({e})") from None
    if len(raw) > MAX_BYTES:
        raise ValueError(f"{p}: unpacks to {len(raw)} bytes, more than {MAX_BYTES}")
    out: Dict[str, bytes] = {}
    try:
        with tarfile.open(fileobj=io.BytesIO(raw), mode="r:") as tar:
            for m in tar.getmembers():
                if m.name not in FILES or not m.isreg() or m.name in out:
                    raise ValueError(f"{p}: unexpected member {m.name!r} (only the files {', '.join(FILES)})")
                f = tar.extractfile(m)
                out[m.name] = f.read() if f else b""
    except tarfile.TarError as e:
        raise ValueError(f"{p}: not a trial archive ({e})") from None
    for need in ("trial.json", "status.json"):
        if need not in out:
            raise ValueError(f"{p}: no {need}")
    return out


def restore(spec: Spec, root: Path, src: Optional[Path] = None, host_build: Optional[Path] = None,
            trials: Optional[Sequence[Trial]] = None) -> List[str]:
    """Unpack the archived finished trials of ``spec`` that ``root`` does not hold finished;
    returns their names. Refuses (ValueError, nothing written) a host of another commit than
    the archive's (``host_build``: the host's BUILD.txt), a trial.json that differs from the
    spec's, or a malformed archive."""
    root = Path(root)
    src = Path(src) if src else archive_dir(spec)
    if src is None or not src.is_dir():
        return []
    todo = []
    for t in trials if trials is not None else spec.trials:
        p = src / f"{t.name}.tar.xz"
        if p.is_file() and not _done(root / t.name):
            todo.append((t, p))
    if not todo:
        return []
    want = build_commit(src / "BUILD.txt")
    have = build_commit(Path(host_build)) if host_build else None
    if want is None:
        raise ValueError(f"{src}: archived trials without BUILD.txt (which commit they ran on)")
    if have != want:
        raise ValueError(
            f"{src} holds finished trials of {want}, but this grid's host is "
            f"{have or 'of unknown build (no BUILD.txt next to it)'}; mixing builds in one grid would "
            "compare two programs. scripts/run_experiment.sh builds the archived commit; or run into "
            "another --out with --no-restore to start over")
    unpacked = []
    for t, p in todo:  # every archive is read and checked before the first is written
        files = _read_archive(p)
        try:
            tj = json.loads(files["trial.json"])
            st = json.loads(files["status.json"])
        except ValueError as e:
            raise ValueError(f"{p}: {e}") from None
        if tj != t.to_json():
            diff = sorted(k for k in set(tj) | set(t.to_json()) if tj.get(k) != t.to_json().get(k))
            raise ValueError(f"{p}: the archived trial has another configuration than the spec's "
                             f"(differs in {', '.join(diff)})")
        if st.get("state") != "done":
            raise ValueError(f"{p}: the archived trial is not finished")
        unpacked.append((t, files))
    for t, files in unpacked:
        d = root / t.name
        d.mkdir(parents=True, exist_ok=True)
        for stale in ("checkpoint.tfms3",):  # a local partial run of the same trial: the archive wins
            try:
                (d / stale).unlink()
            except FileNotFoundError:
                pass
        # status.json last: a restore cut short leaves a trial that is not "done".
        for name, data in sorted(files.items(), key=lambda kv: kv[0] == "status.json"):
            tmp = d / (name + ".tmp")
            tmp.write_bytes(data)
            os.replace(tmp, d / name)
    return [t.name for t, _ in unpacked]
