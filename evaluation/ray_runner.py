"""Episodes as Ray tasks: ``sncm-bench ... --ray [ADDRESS]``.

Each episode (or junction probe) is one Ray task that runs the simulator and drives the policy the
``DriverSpec`` names (a served endpoint every worker reaches, the expert, or a scripted driver). The
driver process keeps the records: each finished task's record is appended once, keyed by its episode
id, to the same resumable results file ``--workers`` writes, so a task Ray retries (its node died)
never writes twice, and the same command run again resumes from the records. Ray schedules, retries
and moves data; nothing here does.

- no address: a local Ray (``ray.init()`` starts one on this machine); an address (``host:port`` or
  ``auto``): an existing cluster (``ray start --head`` on a user's machines, or KubeRay);
- ``max_retries``: how often a task whose worker or node died is run again (Ray's system-failure
  retries; a task that *raises* is not retried: the error is the episode's);
- ``on_error``: a task that raises is reported with its episode id, and the run stops (``stop``, the
  default: the finished records stay, the command resumes) or goes on without it (``continue``).

On these machines every Ray process runs inside a loopback-only network namespace (the tests and
benchmarks start one with ``unshare -n``); on a user's cluster Ray's normal addressing is what they want.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from sncm.errors import SNCMError

ON_ERROR = ("stop", "continue")
_cache: dict = {}  # per Ray worker process: (factory, nocrash, episode_fn) -> (driver, scene)


class EpisodeTaskError(SNCMError):
    """An episode's Ray task raised: the episode id and the error."""

    status_code = 500


@dataclass(frozen=True)
class RayOptions:
    """Where and how episodes run on Ray (``--ray [ADDRESS]``)."""

    address: str | None = None  # None: a local Ray; "host:port" or "auto": an existing cluster
    cpus_per_task: float = 1.0
    max_retries: int = 3
    on_error: str = "stop"

    def __post_init__(self) -> None:
        if self.on_error not in ON_ERROR:
            raise ValueError(f"RayOptions.on_error must be one of {ON_ERROR}, got {self.on_error!r}")
        if self.cpus_per_task <= 0 or self.max_retries < 0:
            raise ValueError(f"RayOptions: bad cpus_per_task or max_retries in {self}")

    def describe(self) -> str:
        return f"ray:{self.address or 'local'}"


def _run_task(factory, nocrash: bool, episode_fn, spec):
    """In a Ray worker: build the driver and scene once per process, run one episode."""
    key = (factory, nocrash, episode_fn)
    if key not in _cache:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        from sncm.evaluation.harness import Scene

        _cache.clear()
        _cache[key] = (factory(), Scene())
    driver, scene = _cache[key]
    return episode_fn(spec, driver, scene, nocrash=nocrash)


def connect(opts: RayOptions) -> None:
    """``ray.init`` once per process (a local Ray without an address)."""
    import ray

    if not ray.is_initialized():
        ray.init(address=opts.address, include_dashboard=False, log_to_driver=False, configure_logging=False)


def ray_episodes(todo: list, factory: Callable, nocrash: bool, episode_fn, opts: RayOptions) -> Iterable:
    """Yield each spec's record as its task finishes (any order); see the module doc for errors."""
    if not todo:
        return
    import ray

    connect(opts)
    task = ray.remote(num_cpus=opts.cpus_per_task, max_retries=opts.max_retries)(_run_task)
    shared = ray.put(factory), ray.put(episode_fn)
    pending = {task.remote(shared[0], nocrash, shared[1], spec): spec for spec in todo}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            spec = pending.pop(ready[0])
            try:
                yield ray.get(ready[0])
            except ray.exceptions.RayError as exc:
                err = EpisodeTaskError(
                    f"episode {spec.id}: {type(exc).__name__}: {str(exc)[:300]}", where=spec.id
                )
                if opts.on_error == "stop":
                    raise err from None
                print(f"sncm-bench: {err.message} (going on: --ray-on-error continue)", file=sys.stderr)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
