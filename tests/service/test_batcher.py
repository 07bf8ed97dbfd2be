"""Micro-batcher: batches are bounded, each caller gets its own slice, a full queue is refused."""

from __future__ import annotations

import asyncio
import threading

import pytest

from sncm.service.batcher import BatcherConfig, MicroBatcher
from sncm.service.errors import InferenceFailedError, QueueFullError


def _echo_runner(log):
    def run(jobs):
        log.append([j.n for j in jobs])
        return [("done", j.payload) for j in jobs]

    return run


def test_concurrent_jobs_are_batched_within_bounds_and_answered_in_order():
    batches: list[list[int]] = []
    b = MicroBatcher(_echo_runner(batches), BatcherConfig(max_batch=8, max_wait_s=0.05, queue_size=100))
    b.start()

    async def main():
        return await asyncio.gather(*(b.submit(i, n=1 + i % 3) for i in range(30)))

    try:
        results = asyncio.run(main())
    finally:
        b.stop()
    assert results == [("done", i) for i in range(30)]  # each caller gets its own job's result
    assert sum(map(sum, batches)) == sum(1 + i % 3 for i in range(30))
    assert all(sum(x) <= 8 for x in batches)
    assert len(batches) < 30  # requests arriving together were gathered


def test_full_queue_is_refused_with_retry_after_and_worker_recovers():
    gate = threading.Event()
    started = threading.Event()

    def run(jobs):
        started.set()
        gate.wait(10)
        return [j.payload for j in jobs]

    b = MicroBatcher(run, BatcherConfig(max_batch=4, max_wait_s=0.0, queue_size=4, retry_after_s=2.0))
    b.start()

    async def main():
        first = asyncio.ensure_future(b.submit("a", n=2))  # taken by the worker, which then blocks
        await asyncio.to_thread(started.wait, 5)
        queued = asyncio.ensure_future(b.submit("b", n=4))  # fills the queue
        await asyncio.sleep(0.01)
        with pytest.raises(QueueFullError) as err:
            await b.submit("c", n=1)
        gate.set()
        return err.value, await first, await queued

    try:
        err, a, q = asyncio.run(main())
    finally:
        b.stop()
    assert err.status_code == 503 and err.headers["Retry-After"] == "2"
    assert "4 of 4 frames" in str(err)
    assert (a, q) == ("a", "b")


def test_a_failing_batch_fails_its_callers_only():
    calls = []

    def run(jobs):
        calls.append(len(jobs))
        if any(j.payload == "boom" for j in jobs):
            raise RuntimeError("graph failed")
        return [j.payload for j in jobs]

    b = MicroBatcher(run, BatcherConfig(max_batch=1, max_wait_s=0.0))
    b.start()

    async def main():
        # the caller gets a clean 500 (the traceback is logged, not sent)
        with pytest.raises(InferenceFailedError, match="inference failed for this batch") as exc:
            await b.submit("boom", n=1)
        assert exc.value.status_code == 500 and "graph failed" not in str(exc.value)
        return await b.submit("fine", n=1)

    try:
        assert asyncio.run(main()) == "fine"
    finally:
        b.stop()


def test_max_wait_lets_a_late_job_join_and_zero_wait_does_not():
    def run_with(wait_s):
        batches: list[list[int]] = []
        b = MicroBatcher(_echo_runner(batches), BatcherConfig(max_batch=8, max_wait_s=wait_s))
        b.start()

        async def main():
            first = asyncio.ensure_future(b.submit("a", n=1))
            await asyncio.sleep(0.05)  # the second arrives 50 ms after the first
            return await asyncio.gather(first, b.submit("b", n=1))

        try:
            asyncio.run(main())
        finally:
            b.stop()
        return batches

    assert run_with(0.5) == [[1, 1]]  # waited for company
    assert run_with(0.0) == [[1], [1]]  # ran the first at once
