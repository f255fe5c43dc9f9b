"""Running a spec's trials on Ray, one tfms3-mujoco process per trial.

Ray schedules the trials (one CPU each): by default a local Ray instance on this machine's
cores (``--num-cpus`` of them; Ray 2.61 refuses the old ``local_mode``, and a local
instance is the same scheduler a cluster runs); ``--address`` joins an existing cluster (then the checkout, the host binary and the
run folder must be at the same paths on every node: a shared file system). Each trial runs
in ``<root>/<trial>/``:

``trial.json``   what the spec asked for (a later spec that asks for something else refuses
                 to reuse the folder)
``status.json``  running / done / failed, host, pid, wall seconds, exit code
``host.log``     the host's output (appended across resumes)
plus what tfms3-mujoco writes (config.json, eval.csv, progress.csv, search.jsonl,
checkpoint.tfms3).

A finished trial (``status.json`` says done) is skipped; a killed one (a checkpoint exists)
resumes from its checkpoint with ``--resume``, which drops the CSV rows written after it,
so nothing is counted twice. A new trial (or one that failed before its first checkpoint)
starts over in its folder with ``--force``, since the files above already fill it and the host
refuses a non-empty ``--out`` otherwise; hosts built before ``--force`` existed (the frozen
copies in ``runs/<grid>/bin/``) get no ``--force``, as they neither know nor need it.
Stopping the driver with SIGINT or SIGTERM stops the hosts gracefully: each gets SIGTERM,
finishes its episode and checkpoints (up to 3 minutes are given), so little is lost. A driver
killed with SIGKILL loses the steps since each trial's last periodic checkpoint
(`checkpoint_every`; Ray then kills the hosts outright).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from .spec import Spec, Trial

__all__ = ["find_host", "find_assets", "host_flags", "host_supports_force", "trial_status", "run_spec", "run_trial"]

REPO = Path(__file__).resolve().parents[4]


def find_host(explicit: Optional[str] = None) -> Path:
    """tfms3-mujoco: ``--host``, ``$TFMS3_MUJOCO``, the checkout's build/, then PATH."""
    import shutil

    for c in (explicit, os.environ.get("TFMS3_MUJOCO"), REPO / "build" / "tfms3-mujoco", shutil.which("tfms3-mujoco")):
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return Path(c).resolve()
    raise FileNotFoundError(
        "tfms3-mujoco not found: run 'make tfms3-mujoco' in the checkout (build/tfms3-mujoco), "
        "or give --host PATH / TFMS3_MUJOCO")


def find_assets(explicit: Optional[str] = None) -> Path:
    """Gymnasium's MuJoCo XML folder: ``--assets``, ``$TFMS3_ASSETS``, the checkout's build/assets."""
    for c in (explicit, os.environ.get("TFMS3_ASSETS"), REPO / "build" / "assets"):
        if c and (Path(c) / "half_cheetah.xml").is_file():
            return Path(c).resolve()
    raise FileNotFoundError("gymnasium's MuJoCo assets not found: run scripts/setup.sh (build/assets), "
                            "or give --assets DIR / TFMS3_ASSETS")


# (real path, mtime_ns, size) of a host binary -> whether its --help lists --force.
_FORCE_SUPPORT: Dict[Any, bool] = {}


def host_flags(host: Any) -> frozenset:
    """Which of the optional flags ``--force`` and ``--search-envs`` the tfms3-mujoco binary
    ``host`` knows, from its ``--help``; asked once per binary (a rebuilt one is asked again).
    Frozen grid hosts may predate either. Stdlib only, as run_trial uses it on the Ray workers."""
    import os as _os
    import re
    import subprocess

    try:
        st = _os.stat(host)
    except OSError:
        return frozenset()
    key = (_os.path.realpath(host), st.st_mtime_ns, st.st_size)
    if key not in _FORCE_SUPPORT:
        try:
            r = subprocess.run([str(host), "--help"], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, timeout=120)
        except (OSError, subprocess.SubprocessError):
            return frozenset()  # not cached: a busy machine may answer the next time
        text = r.stdout.decode("utf-8", "replace")
        _FORCE_SUPPORT[key] = frozenset(
            f for f in ("--force", "--search-envs")
            if r.returncode == 0 and re.search(r"(^|\s)" + f + r"\b", text) is not None)
    return _FORCE_SUPPORT[key]


def host_supports_force(host: Any) -> bool:
    """Whether ``host`` knows ``--force`` (:func:`host_flags`)."""
    return "--force" in host_flags(host)


def _read_json(p: Path) -> Optional[Dict[str, Any]]:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def _write_json(p: Path, obj: Dict[str, Any]) -> None:
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(tmp, p)


def trial_status(root: Path, t: Trial) -> str:
    """``done``, ``resume`` (a checkpoint to continue from), ``failed`` or ``new``."""
    d = root / t.name
    st = _read_json(d / "status.json") or {}
    if st.get("state") == "done":
        return "done"
    if (d / "checkpoint.tfms3").is_file():
        return "resume"
    return "failed" if st.get("state") == "failed" else "new"


def _check_same_trial(root: Path, t: Trial) -> None:
    old = _read_json(root / t.name / "trial.json")
    if old is not None and old != t.to_json():
        diff = sorted(k for k in set(old) | set(t.to_json()) if old.get(k) != t.to_json().get(k))
        raise ValueError(
            f"{root / t.name} holds a trial with another configuration (differs in {', '.join(diff)}): "
            "give the experiment another name or --out, or delete that folder")


def _tail_line(p: Path) -> Optional[List[str]]:
    """The last CSV row of ``p`` (None when there is none)."""
    try:
        with open(p, "rb") as f:
            f.seek(0, 2)
            n = f.tell()
            f.seek(max(0, n - 4096))
            lines = f.read().decode("utf-8", "replace").strip().splitlines()
    except OSError:
        return None
    if len(lines) < 2 and n <= 4096:
        return None
    return lines[-1].split(",") if lines else None


def progress_line(root: Path, t: Trial) -> str:
    """One line: where the trial stands (steps, last eval, rate, ETA), from its CSV files."""
    d = root / t.name
    row = _tail_line(d / "progress.csv")  # env_step,episode,return,length,wall_s
    ev = _tail_line(d / "eval.csv")       # env_step,eval_mean,eval_std,total_env_steps
    st = _read_json(d / "status.json") or {}
    if not row:
        return f"  {t.name:<40} starting"
    try:
        step, wall = int(row[0]), float(row[4])
        start = int(st.get("start_step", 0))
        # A rate only for a trial that is running now: a queued one's CSVs are from an earlier
        # run and its status.json has no start time to measure from.
        started = st.get("started") if st.get("state") == "running" else None
        elapsed = time.time() - float(started) if started is not None else 0.0
        rate = (step - start) / elapsed if step > start and elapsed > 1.0 else 0.0
        eta = (t.steps - step) / rate if rate > 0 else float("nan")
        eta_s = f"ETA {int(eta // 3600):d}:{int(eta % 3600 // 60):02d}" if eta == eta else "ETA -"
        rate_s = f"{rate:6.1f} steps/s" if rate > 0 else "     - steps/s"
        ev_s = f"eval {float(ev[1]):8.1f}" if ev else "eval -"
        return (f"  {t.name:<40} {step / 1e3:7.1f}k/{t.steps / 1e3:g}k  {ev_s}  ret {float(row[2]):8.1f}  "
                f"{rate_s}  {eta_s}  (wall {wall / 60:.0f} min)")
    except (ValueError, IndexError):
        return f"  {t.name:<40} running"


def trial_cpus(t: Trial) -> int:
    """The CPUs a trial takes from Ray: its `threads` (the TD3 update's and the rollouts')."""
    try:
        return max(1, int(t.sets.get("threads", "1")))
    except ValueError:
        return 1


def run_trial(trial: Dict[str, Any], trial_dir: str, host: str, assets: str) -> Dict[str, Any]:
    """Run (or resume) one trial to its end. Self-contained (stdlib only): Ray ships it by
    value to workers that may not have tfms3 installed. ``trial["host_flags"]``, when given,
    lists the optional flags ``host`` knows (run_spec asks once per grid); else it is asked here."""
    import ctypes
    import json as _json
    import os as _os
    import signal
    import socket
    import subprocess
    import time as _time

    d = trial_dir
    _os.makedirs(d, exist_ok=True)
    ckpt = _os.path.join(d, "checkpoint.tfms3")
    resume = _os.path.isfile(ckpt)
    flags = trial["host_flags"] if "host_flags" in trial else host_flags(host)
    force = not resume and "--force" in flags
    # As many search env instances as the trial has CPUs from Ray (its `threads`): the rounds'
    # results are the same on any number.
    args = ([host] + trial["host_args"] + ["--out", d, "--assets", assets]
            + (["--search-envs", str(trial.get("cpus", 1))] if "--search-envs" in flags else [])
            + (["--resume"] if resume else []) + (["--force"] if force else []))
    start_step = 0
    if resume:
        try:  # the progress line's rate counts this process's steps only
            with open(_os.path.join(d, "progress.csv")) as f:
                rows = f.read().strip().splitlines()
            start_step = int(rows[-1].split(",")[0]) if len(rows) > 1 else 0
        except (OSError, ValueError):
            start_step = 0

    def status(**kw: Any) -> None:
        p = _os.path.join(d, "status.json")
        with open(p + ".tmp", "w") as f:
            f.write(_json.dumps(kw, indent=1) + "\n")
        _os.replace(p + ".tmp", p)

    def die_with_parent() -> None:
        # SIGTERM to the host when this worker dies: the host then checkpoints and exits.
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except OSError:
            pass

    def cpu() -> str:
        # Which SIMD path the host's kernels took (they dispatch at run time): trials of one
        # grid may run on different machines, and the report says so.
        try:
            with open("/proc/cpuinfo") as f:
                info = f.read()
        except OSError:
            return "unknown"
        model = next((l.split(":", 1)[1].strip() for l in info.splitlines() if l.startswith("model name")), "unknown")
        flags = next((l.split(":", 1)[1].split() for l in info.splitlines() if l.startswith("flags")), [])
        isa = "avx512" if "avx512f" in flags else "avx2" if "avx2" in flags else "scalar"
        return f"{model} ({isa})"

    t0 = _time.time()
    machine = {"host": socket.gethostname(), "cpu": cpu()}
    status(state="running", **machine, started=t0, start_step=start_step, resumed=resume,
           command=args)
    with open(_os.path.join(d, "host.log"), "ab") as log:
        log.write(f"\n# {_time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(args)}\n".encode())
        log.flush()
        proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                preexec_fn=die_with_parent)
        status(state="running", **machine, started=t0, start_step=start_step, resumed=resume,
               command=args, pid=proc.pid)
        try:
            rc = proc.wait()
        except BaseException:
            proc.terminate()
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
            raise
    wall = _time.time() - t0
    tail = ""
    try:
        with open(_os.path.join(d, "host.log"), "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 1500))
            tail = f.read().decode("utf-8", "replace")
    except OSError:
        pass
    state = "done" if rc == 0 else "failed"
    status(state=state, **machine, started=t0, start_step=start_step, resumed=resume,
           command=args, returncode=rc, wall_s=wall)
    return {"name": trial["name"], "state": state, "returncode": rc, "wall_s": wall, "log_tail": tail}


def run_spec(spec: Spec, root: Path, address: Optional[str] = None, num_cpus: Optional[int] = None,
             host: Optional[str] = None, assets: Optional[str] = None,
             progress_every: float = 60.0, only: Sequence[str] = (), out=None,
             restore: bool = True) -> int:
    """Run every trial of ``spec`` that is not done; returns the number of failed trials.
    With ``restore``, the finished trials archived next to the spec (:mod:`.archive`) are
    unpacked into ``root`` first and count as done."""
    from . import archive
    from .spec import select

    # sys.stdout at call time (a default bound at import would miss a later redirection).
    out = out if out is not None else sys.stdout

    root = Path(root).resolve()
    trials = select(spec.trials, only)
    if not trials:
        raise ValueError(f"no trial of {spec.name} matches {list(only)}")
    host_p, assets_p = find_host(host), find_assets(assets)
    for t in trials:
        _check_same_trial(root, t)
    root.mkdir(parents=True, exist_ok=True)
    if spec.path is not None:
        (root / "spec.toml").write_text(Path(spec.path).read_text())
    if restore:
        got = archive.restore(spec, root, host_build=host_p.parent / "BUILD.txt", trials=trials)
        if got:
            print(f"tfms3.experiments: {spec.name}: {len(got)} finished trial(s) restored from "
                  f"{archive.archive_dir(spec)}", file=out, flush=True)
    states = {t.name: trial_status(root, t) for t in trials}
    todo = [t for t in trials if states[t.name] != "done"]
    counts = {s: sum(1 for v in states.values() if v == s) for s in ("done", "resume", "failed", "new")}
    print(f"tfms3.experiments: {spec.name}: {len(trials)} trials in {root} "
          f"({counts['done']} done, {counts['resume']} to resume, {counts['failed']} failed before, "
          f"{counts['new']} new); host {host_p}", file=out, flush=True)
    if not todo:
        return 0
    for t in todo:
        (root / t.name).mkdir(parents=True, exist_ok=True)
        _write_json(root / t.name / "trial.json", t.to_json())
        _write_json(root / t.name / "status.json", {"state": "queued", "was": states[t.name]})

    try:
        import ray
        from ray import cloudpickle
    except ImportError as e:
        raise ImportError("tfms3.experiments runs trials on Ray: pip install 'tfms3[experiments]'") from e

    # Ship run_trial by value: workers need no tfms3 on their path.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    kw: Dict[str, Any] = {"include_dashboard": False, "log_to_driver": True, "ignore_reinit_error": True}
    if address:
        kw["address"] = address
    else:
        kw["num_cpus"] = num_cpus or os.cpu_count() or 1
        need = max(trial_cpus(t) for t in todo)
        if need > kw["num_cpus"]:
            raise ValueError(f"{spec.name}: a trial with threads = {need} needs {need} CPUs, this run has "
                             f"--num-cpus {kw['num_cpus']} (it would never be scheduled)")
    started_here = not ray.is_initialized()
    ray.init(**kw)
    failed = 0
    import signal
    import socket

    def _stop(signum, _frame):
        raise KeyboardInterrupt(f"signal {signum}")

    # Background jobs start with SIGINT ignored; both signals stop the grid gracefully.
    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    futures: Dict[Any, Trial] = {}
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_trial)
        flags = sorted(host_flags(host_p))
        for t in todo:
            payload = {**t.to_json(), "host_args": t.host_args(), "host_flags": flags, "cpus": trial_cpus(t)}
            futures[remote.options(num_cpus=trial_cpus(t)).remote(payload, str(root / t.name), str(host_p),
                                                                  str(assets_p))] = t
        n_done = counts["done"]
        last = time.time()
        while futures:
            ready, _ = ray.wait(list(futures), num_returns=1, timeout=max(1.0, progress_every))
            for ref in ready:
                t = futures.pop(ref)
                try:
                    r = ray.get(ref)
                except Exception as e:  # the worker died: the trial resumes on the next run
                    r = {"name": t.name, "state": "failed", "returncode": None, "wall_s": 0.0, "log_tail": str(e)}
                if r["state"] == "done":
                    n_done += 1
                    print(f"[{n_done}/{len(trials)}] done    {t.name}  ({r['wall_s'] / 60:.1f} min this run)",
                          file=out, flush=True)
                else:
                    failed += 1
                    tail = " | ".join(r["log_tail"].strip().splitlines()[-3:])
                    print(f"[{n_done}/{len(trials)}] FAILED  {t.name} (exit {r['returncode']}): {tail}",
                          file=out, flush=True)
            if futures and time.time() - last >= progress_every:
                last = time.time()
                running = [t for t in futures.values()
                           if (_read_json(root / t.name / "status.json") or {}).get("state") == "running"]
                waiting = len(futures) - len(running)
                print(f"{time.strftime('%H:%M:%S')} {n_done}/{len(trials)} done, {len(running)} running, "
                      f"{waiting} waiting", file=out, flush=True)
                for t in running:
                    print(progress_line(root, t), file=out, flush=True)
    except KeyboardInterrupt:
        # SIGTERM to this machine's running hosts: each ends its episode and checkpoints.
        me = socket.gethostname()
        pids = []
        for t in futures.values():
            st = _read_json(root / t.name / "status.json") or {}
            if st.get("state") == "running" and st.get("host") == me and st.get("pid"):
                pids.append(int(st["pid"]))
        print(f"tfms3.experiments: stopping: SIGTERM to {len(pids)} host(s), waiting for their checkpoints",
              file=out, flush=True)
        for pid in pids:
            try:
                os.kill(pid, signal.SIGTERM)
            except OSError:
                pass
        deadline = time.time() + 180
        for sig in old:
            signal.signal(sig, signal.SIG_IGN)  # a second signal must not cut the wait short
        while time.time() < deadline and any(_alive(p) for p in pids):
            time.sleep(1)
        raise
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if started_here:
            ray.shutdown()
    return failed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    # A zombie (exited, not yet reaped by its Ray worker) counts as gone.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False
