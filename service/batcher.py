"""Micro-batcher: gathers frames from many concurrent requests into one inference batch.

Requests are queued from the event loop; one worker thread takes the oldest, waits at most
``max_wait_s`` after its arrival for others to join (up to ``max_batch`` frames), runs the batch and
hands each caller its slice through its asyncio future. The queue is bounded in frames: a request
that does not fit gets ``QueueFullError`` (503 + Retry-After) at once instead of waiting in a pile.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from sncm.errors import SNCMError
from sncm.service.errors import BatchTimeoutError, InferenceFailedError, QueueFullError

log = logging.getLogger("sncm.service")


@dataclass(frozen=True)
class BatcherConfig:
    """Bounds of the micro-batcher."""

    max_batch: int = 32  # [frames] per inference call
    max_wait_s: float = 0.0  # [s] the first frame of a batch waits at most this long for company
    queue_size: int = 512  # [frames] waiting, beyond which requests are refused
    retry_after_s: float = 1.0  # [s] sent with the refusal
    timeout_s: float = (
        10.0  # [s] a caller waits at most this for its batch; the worker counts as hung after it
    )

    def __post_init__(self) -> None:
        if self.max_batch < 1:
            raise ValueError(f"BatcherConfig.max_batch must be >= 1, got {self.max_batch}")
        if self.max_wait_s < 0:
            raise ValueError(f"BatcherConfig.max_wait_s must be >= 0, got {self.max_wait_s}")
        if self.queue_size < 1:
            raise ValueError(f"BatcherConfig.queue_size must be >= 1, got {self.queue_size}")
        if self.timeout_s <= 0:
            raise ValueError(f"BatcherConfig.timeout_s must be > 0, got {self.timeout_s}")


@dataclass
class Job:
    """One request's frames on their way through the batcher."""

    payload: Any  # what the runner needs (arrays of this request's frames)
    n: int  # frames
    future: asyncio.Future
    loop: asyncio.AbstractEventLoop
    enqueued_at: float = field(default_factory=time.perf_counter)


# runner(jobs) -> one result per job, in order; runs on the worker thread.
Runner = Callable[[Sequence[Job]], Sequence[Any]]


def _time_out(fut: asyncio.Future, seconds: float) -> None:
    if not fut.done():
        fut.set_exception(BatchTimeoutError(f"inference did not answer within {seconds:g} s"))


def _resolve(fut: asyncio.Future, result: Any, exc: BaseException | None) -> None:
    if fut.done():  # the caller went away (client disconnected): nothing to deliver
        return
    if exc is not None:
        fut.set_exception(exc)
    else:
        fut.set_result(result)


class MicroBatcher:
    """Bounded queue + one inference worker thread; ``submit`` is awaited from the event loop."""

    def __init__(
        self,
        runner: Runner,
        config: BatcherConfig,
        on_batch: Callable[[int, float, float], None] | None = None,
        after_delivery: Callable[[list], None] | None = None,
    ):
        self._runner = runner
        self.config = config
        self._on_batch = on_batch  # (frames, inference seconds, oldest queue wait seconds)
        # bookkeeping that no caller waits for (the drift monitor): called with the batch's results
        # once the answers are on their way
        self._after_delivery = after_delivery
        self._queue: deque[Job] = deque()
        self._pending = 0  # frames in the queue
        self._cond = threading.Condition()
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._busy_since: float | None = None  # perf_counter when the running batch started

    @property
    def pending_frames(self) -> int:
        return self._pending

    def health(self) -> str | None:
        """``None`` when the worker is alive and not stuck; else why it is not."""
        thread = self._thread
        if thread is None or not thread.is_alive():
            return "the inference worker is not running"
        busy = self._busy_since
        if busy is not None and time.perf_counter() - busy > self.config.timeout_s:
            return f"the inference worker has been running one batch for over {self.config.timeout_s:g} s"
        return None

    def start(self) -> None:
        if self._thread is None:
            self._stopping = False
            self._thread = threading.Thread(target=self._work, name="sncm-batcher", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Finish what is queued, then end the worker."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    async def submit(self, payload: Any, n: int) -> Any:
        """Queue ``n`` frames and wait for their result; ``QueueFullError`` when they do not fit."""
        if n > self.config.queue_size:
            raise ValueError(f"a job of {n} frames can never fit a queue of {self.config.queue_size}")
        loop = asyncio.get_running_loop()
        job = Job(payload, n, loop.create_future(), loop)
        with self._cond:
            if self._stopping or self._thread is None:
                raise QueueFullError("the server is shutting down", retry_after_s=self.config.retry_after_s)
            if self._pending + n > self.config.queue_size:
                raise QueueFullError(
                    f"inference queue full ({self._pending} of {self.config.queue_size} frames waiting)",
                    retry_after_s=self.config.retry_after_s,
                )
            self._queue.append(job)
            self._pending += n
            self._cond.notify()
        timer = loop.call_later(self.config.timeout_s, _time_out, job.future, self.config.timeout_s)
        try:
            return await job.future
        finally:
            timer.cancel()

    def _take_batch(self) -> list[Job] | None:
        """Block for the oldest job, then gather more until the batch is full or its wait is up."""
        cfg = self.config
        with self._cond:
            while not self._queue:
                if self._stopping:
                    return None
                self._cond.wait()
            batch = [self._queue.popleft()]
            n = batch[0].n
            deadline = batch[0].enqueued_at + cfg.max_wait_s
            while n < cfg.max_batch:
                if self._queue:
                    if n + self._queue[0].n > cfg.max_batch:
                        break
                    job = self._queue.popleft()
                    batch.append(job)
                    n += job.n
                    continue
                remaining = deadline - time.perf_counter()
                if remaining <= 0 or self._stopping:
                    break
                self._cond.wait(remaining)
            self._pending -= n
            return batch

    def _work(self) -> None:
        while (batch := self._take_batch()) is not None:
            t0 = self._busy_since = time.perf_counter()
            try:
                results, exc = self._runner(batch), None
            except SNCMError as e:  # e.g. no bundle: the callers get its status
                results, exc = [None] * len(batch), e
            except Exception:  # a bug or a runtime failure: logged here, a clean 500 for every caller
                log.exception("inference failed for a batch of %d jobs", len(batch))
                results, exc = [None] * len(batch), InferenceFailedError("inference failed for this batch")
            elapsed = time.perf_counter() - t0
            for job, result in zip(batch, results, strict=True):
                try:
                    job.loop.call_soon_threadsafe(_resolve, job.future, result, exc)
                except RuntimeError:  # that caller's event loop is closed (shutdown): nobody to tell
                    pass
            if self._after_delivery is not None and exc is None:
                try:
                    self._after_delivery(results)
                except Exception:  # bookkeeping must never stop the worker
                    log.exception("after-batch bookkeeping failed")
            self._busy_since = None
            if self._on_batch is not None:
                self._on_batch(sum(j.n for j in batch), elapsed, t0 - batch[0].enqueued_at)
