"""What a study's engine costs before it runs anything: submitit's local executor against a
local Ray instance, on this machine (docs/DESIGN.md, "Studies on a cluster", why submitit).

    python scripts/engine_overhead.py                       # submitit (the project's venv)
    python -m venv /tmp/rayvenv && /tmp/rayvenv/bin/pip install ray==2.60.0 psutil
    /tmp/rayvenv/bin/python scripts/engine_overhead.py --engine ray --cpus 2

Each engine runs a trivial job (x + 1) once, then two at once, and the script prints one
markdown row: import time, start-up (Ray: `ray.init`, its GCS, raylet and workers; submitit:
none, it starts a process per job), the first job's round trip, the two jobs', and the
resident memory of the processes the engine keeps alive between jobs. A study's job runs for
tens of minutes, so these are costs per study (Ray's daemons stay up beside the jobs on every
node) rather than per job. Run it on a machine doing nothing else, or say what else ran.
"""

from __future__ import annotations

import argparse
import itertools
import os
import tempfile
import time

import psutil


def job(x: int) -> int:
    return x + 1


def _daemons_mib(*marks: str) -> tuple[int, float]:
    """(count, resident MiB) of the other processes whose command line holds one of `marks`."""
    me = os.getpid()
    procs = [
        p
        for p in psutil.process_iter(["cmdline"])
        if p.pid != me and any(m in " ".join(p.info["cmdline"] or []) for m in marks)
    ]
    return len(procs), sum(p.memory_info().rss for p in procs) / 2**20


def submitit_row(cpus: int) -> list[str]:
    t0 = time.perf_counter()
    import submitit

    t1 = time.perf_counter()
    ex = submitit.AutoExecutor(folder=tempfile.mkdtemp(prefix="engine-"), cluster="local")
    ex.update_parameters(timeout_min=5, cpus_per_task=1)
    t2 = time.perf_counter()
    assert ex.submit(job, 1).result() == 2
    t3 = time.perf_counter()
    with ex.batch():
        jobs = [ex.submit(job, i) for i in range(cpus)]
    assert [j.result() for j in jobs] == [i + 1 for i in range(cpus)]
    t4 = time.perf_counter()
    n, mib = _daemons_mib("submitit.local")  # none between jobs: each job is its own process
    return _row("submitit (local)", (t0, t1, t2, t3, t4), n, mib)


def ray_row(cpus: int) -> list[str]:
    t0 = time.perf_counter()
    import ray

    t1 = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False)
    t2 = time.perf_counter()
    remote = ray.remote(num_cpus=1, max_retries=1)(job)
    assert ray.get(remote.remote(1)) == 2
    t3 = time.perf_counter()
    assert ray.get([remote.remote(i) for i in range(cpus)]) == [i + 1 for i in range(cpus)]
    t4 = time.perf_counter()
    n, mib = _daemons_mib("ray::", "/ray/", "raylet", "gcs_server")
    ray.shutdown()
    return _row("Ray (local instance)", (t0, t1, t2, t3, t4), n, mib)


def _row(engine: str, t: tuple[float, ...], n: int, mib: float) -> list[str]:
    """The markdown row of an engine: the intervals between its time stamps, its daemons."""
    return [engine, *(f"{b - a:.2f}" for a, b in itertools.pairwise(t)), f"{n} / {mib:.0f}"]


HEADER = (
    "| engine | import [s] | start-up [s] | first job [s] | jobs at once [s] "
    "| processes kept / RSS [MiB] |\n|---|---|---|---|---|---|"
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", choices=["submitit", "ray"], default="submitit")
    ap.add_argument("--cpus", type=int, default=2, help="jobs at once (Ray: num_cpus)")
    args = ap.parse_args(argv)
    row = (submitit_row if args.engine == "submitit" else ray_row)(args.cpus)
    print(HEADER)
    print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
