"""Run many episodes in worker processes (or as Ray tasks), with a progress bar and a resumable results file.

The results file is JSON Lines, one finished episode per line, keyed by episode id, written and
flushed as each episode ends. Running the same benchmark again skips the episodes already there;
a line whose spec fingerprint or policy differs from the current run is refused (it belongs to
another protocol, seed or policy), naming the file and the episode.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from sncm.clients.agent import DrivingAgent, PostProcessConfig, ServedPolicy
from sncm.errors import InvalidInputError
from sncm.evaluation import records
from sncm.evaluation.harness import AgentDriver, Driver, ExpertDriver, Scene, run_episode
from sncm.evaluation.ray_runner import RayOptions, ray_episodes
from sncm.evaluation.records import EpisodeRecord
from sncm.progress import bar as progress_bar


class ResultsFileError(InvalidInputError):
    """A results file that cannot be resumed: unreadable, or from another protocol or policy."""


@dataclass(frozen=True)
class DriverSpec:
    """A picklable recipe for a driver, built once in each worker process."""

    kind: str  # "expert", "http" or "scripted"
    name: str
    url: str | None = None
    script: str | None = None  # scripted drivers: straight, left, right, stop (sncm.evaluation.scripted)
    binary: bool = True
    image_format: str = "raw"
    post: PostProcessConfig = field(default_factory=PostProcessConfig)
    grpc_target: str | None = None  # host:port: the served policy over gRPC ModelInfer instead of /act

    def __post_init__(self) -> None:
        if self.kind not in ("expert", "http", "scripted"):
            raise ValueError(f"DriverSpec.kind must be 'expert', 'http' or 'scripted', got {self.kind!r}")
        if self.kind == "scripted" and not self.script:
            raise ValueError("a scripted driver needs a script name")
        if self.kind == "http" and not self.url:
            raise ValueError("an http driver needs a url")

    def __call__(self) -> Driver:
        if self.kind == "expert":
            return ExpertDriver()
        if self.kind == "scripted":
            from sncm.evaluation.scripted import scripted_driver

            return scripted_driver(self.script)
        agent = f"bench-{os.getpid()}"
        if self.grpc_target:
            from sncm.clients.grpc_client import GrpcActClient

            grpc_client = GrpcActClient(self.grpc_target, timeout=60.0, agent_id=agent)
            return AgentDriver(DrivingAgent(ServedPolicy(grpc_client), self.post), self.name)
        from sncm.clients.client import ActClient

        client = ActClient(
            self.url,
            binary=self.binary,
            image_format=self.image_format,
            timeout=60.0,
            agent_id=agent,
        )
        return AgentDriver(DrivingAgent(ServedPolicy(client), self.post), self.name)


def read_results(path: Path, kind: type = EpisodeRecord) -> list[dict]:
    """Rows of a JSONL results file, each checked against its record kind (``sncm.evaluation.records``;
    a torn last line from an interrupted run is dropped)."""
    try:
        return records.read_rows(path, kind)
    except records.RecordError as exc:
        raise ResultsFileError(exc.message, where=exc.where) from None


def repair_tail(path: Path) -> None:
    """Drop a torn last line (an interrupted write) so the next record starts on a line of its own."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        path.write_bytes(data[: data.rfind(b"\n") + 1])


def resume_state(
    path: Path, specs: list, policy: str, run_key: str | None = None, kind: type = EpisodeRecord
) -> dict[str, dict]:
    """The finished records of ``path`` that belong to ``specs``, by id; refuses foreign ones."""
    by_id = {s.id: s for s in specs}
    done: dict[str, dict] = {}
    for rec in read_results(path, kind):
        spec = by_id.get(rec.get("id"))
        if spec is None:
            continue  # an episode outside this (smaller) selection: kept in the file, not used
        if rec.get("fingerprint") != spec.fingerprint():
            raise ResultsFileError(
                f"episode {rec['id']} was run with another protocol or seed (fingerprint {rec.get('fingerprint')}, "
                f"now {spec.fingerprint()}); use another --out or --restart",
                where=str(path),
            )
        if run_key is not None and rec.get("run_key") != run_key:
            raise ResultsFileError(
                f"episode {rec['id']} was run with other settings (run key {rec.get('run_key')}, now {run_key}: "
                "post-processing, nocrash, traffic or the served bundle differ); use another --out or --restart",
                where=str(path),
            )
        if rec.get("policy") != policy:
            raise ResultsFileError(
                f"episode {rec['id']} was driven by {rec.get('policy')!r}, this run drives {policy!r}; "
                "use another --out or --restart",
                where=str(path),
            )
        done[rec["id"]] = rec
    return done


# -- worker processes ---------------------------------------------------------------------------
_worker: dict = {}
EpisodeFn = Callable[
    ..., "records._Record"
]  # (spec, driver, scene, *, nocrash) -> record: run_episode, run_probe


def _init_worker(factory: Callable[[], Driver], nocrash: bool, episode_fn: EpisodeFn) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _worker.update(driver=factory(), scene=Scene(), nocrash=nocrash, episode_fn=episode_fn)


def _run_one(spec):
    return _worker["episode_fn"](spec, _worker["driver"], _worker["scene"], nocrash=_worker["nocrash"])


def _episodes(
    todo: list,
    factory: Callable[[], Driver],
    workers: int | RayOptions,
    nocrash: bool,
    episode_fn: EpisodeFn = run_episode,
) -> Iterable:
    if isinstance(workers, RayOptions):
        yield from ray_episodes(todo, factory, nocrash, episode_fn, workers)
        return
    if workers <= 1:
        driver, scene = factory(), Scene()
        for spec in todo:
            yield episode_fn(spec, driver, scene, nocrash=nocrash)
        return
    ctx = mp.get_context("spawn")  # fresh interpreters: no inherited sockets, threads or onnxruntime state
    with ctx.Pool(workers, initializer=_init_worker, initargs=(factory, nocrash, episode_fn)) as pool:
        yield from pool.imap_unordered(_run_one, todo, chunksize=1)


@dataclass
class RunStats:
    """What this invocation did (a resumed run counts only its own episodes)."""

    ran: int = 0
    resumed: int = 0
    steps: int = 0
    wall_s: float = 0.0

    @property
    def episodes_per_s(self) -> float | None:
        return self.ran / self.wall_s if self.ran and self.wall_s > 0 else None

    @property
    def steps_per_s(self) -> float | None:
        return self.steps / self.wall_s if self.steps and self.wall_s > 0 else None


def run_episodes(
    specs: list,
    factory: Callable[[], Driver],
    *,
    policy: str,
    results_path: Path,
    workers: int | RayOptions = 1,
    nocrash: bool = False,
    progress: bool = True,
    run_key: str | None = None,
    episode_fn: EpisodeFn = run_episode,
    kind: type = EpisodeRecord,
    desc: str = "sncm-bench",
) -> tuple[list[dict], RunStats]:
    """Run every spec not yet in ``results_path``; returns all records in spec order (a spec whose Ray
    task raised under ``on_error="continue"`` has none) and the stats.

    ``specs``: ``EpisodeSpec``s (``episode_fn`` = ``run_episode``) or junction probes (``run_probe``);
    anything with ``id``, ``fingerprint()`` and ``time_budget_s``; ``kind`` the record class
    ``episode_fn`` returns (``EpisodeRecord``, ``ProbeRecord``). Returns the records' rows. ``run_key``: a digest of every
    setting that changes outcomes besides the spec (post-processing, nocrash, the served bundle);
    a record with another key is refused, so a changed setting never reuses old results.
    ``workers``: local processes (an int), or ``RayOptions`` (episodes as Ray tasks,
    ``sncm.evaluation.ray_runner``); either way this process appends each record once, by id."""
    results_path.parent.mkdir(parents=True, exist_ok=True)
    done = resume_state(results_path, specs, policy, run_key, kind)
    repair_tail(results_path)
    todo = [s for s in specs if s.id not in done]
    # Long episodes first, so no worker is left with one long one at the end.
    todo.sort(key=lambda s: -s.time_budget_s)
    stats = RunStats(resumed=len(done))
    t0 = time.perf_counter()
    bar = progress_bar(
        total=len(specs),
        initial=len(done),
        desc=f"{desc} {policy}",
        unit="ep",
        disable=not progress,
        dynamic_ncols=True,
    )
    successes = sum(bool(r.get("success", r.get("followed"))) for r in done.values())
    with results_path.open("a") as fh:
        for record in _episodes(todo, factory, workers, nocrash, episode_fn):
            if not isinstance(record, kind):
                raise TypeError(
                    f"{episode_fn.__name__} returned {type(record).__name__}, not {kind.__name__}"
                )
            if run_key is not None:
                record = record.with_run_key(run_key)
            rec = record.to_row()
            if rec["id"] in done:  # a result delivered twice (a retried task): written once
                continue
            records.append(fh, record)
            done[rec["id"]] = rec
            stats.ran += 1
            stats.steps += int(rec["steps"])
            successes += bool(rec.get("success", rec.get("followed")))
            bar.update(1)
            bar.set_postfix(success=f"{100 * successes / len(done):.0f}%", refresh=False)
    bar.close()
    stats.wall_s = time.perf_counter() - t0
    return [done[s.id] for s in specs if s.id in done], stats  # a failed task (on_error continue) has none
