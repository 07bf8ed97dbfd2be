"""Which frames each training step reads: a pure function of (seed, step, rank).

Resuming exactly needs the data order to be reproducible from a checkpoint; making it a function
of the step (rather than the state of an iterator) means nothing about the order has to be saved.
Frames are drawn from *streams*: a stream is the endless concatenation of per-epoch permutations
of some frames (permutation e = ``default_rng([seed, stream, e])``), so every frame is seen once
per epoch of its stream, as with a shuffling sampler.

- Uniform: one stream over every frame. Micro-batch g (= step * world + rank) is positions
  [g*B, (g+1)*B) of it, so the ranks of one step share out one global batch, like
  ``DistributedSampler``, and one process with batch W*B reads the same frames in the same order.
- Command-balanced (CIL): one stream per command; each micro-batch takes an equal quota per
  command present in the data (the remainder of B / #commands goes to the first commands).

Each key is ``(frame index, augmentation seed)``; the seed is derived from (seed, step, rank,
position) so augmentations are reproducible too.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from sncm.commands import COMMANDS

_UNIFORM_STREAM = 99  # stream id of the uniform stream (command streams use the branch index)


def derive_seed(*parts: int) -> int:
    """A 63-bit seed from integers (seed, step, rank, ...); equal inputs give equal seeds."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, np.uint64)[0] >> 1)


class _Stream:
    """Endless per-epoch permutations of ``items``, read by absolute position."""

    def __init__(self, items: np.ndarray, seed: int, stream_id: int) -> None:
        self.items = np.asarray(items, dtype=np.int64)
        self.seed, self.stream_id = seed, stream_id
        self._cache: dict[int, np.ndarray] = {}

    def _perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._cache:
            if len(self._cache) >= 2:
                self._cache.pop(min(self._cache))
            rng = np.random.default_rng([self.seed, self.stream_id, epoch])
            self._cache[epoch] = self.items[rng.permutation(len(self.items))]
        return self._cache[epoch]

    def take(self, start: int, count: int) -> np.ndarray:
        n = len(self.items)
        out, pos = [], start
        while len(out) < count:
            epoch, offset = divmod(pos, n)
            chunk = self._perm(epoch)[offset : offset + count - len(out)]
            out.extend(chunk.tolist())
            pos += len(chunk)
        return np.asarray(out, dtype=np.int64)


class StepBatchSampler:
    """Batch sampler for ``DataLoader(batch_sampler=...)``: steps ``start_step .. stop_step - 1``.

    ``commands`` (branch index per frame) is needed only when ``balanced``.
    """

    def __init__(
        self,
        n_frames: int,
        batch_size: int,
        *,
        seed: int,
        start_step: int = 0,
        stop_step: int,
        rank: int = 0,
        world_size: int = 1,
        balanced: bool = False,
        commands: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        if n_frames <= 0 or batch_size <= 0:
            raise ValueError(f"need n_frames > 0 and batch_size > 0, got {n_frames}, {batch_size}")
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} out of range for world size {world_size}")
        if not 0 <= start_step <= stop_step:
            raise ValueError(f"need 0 <= start_step <= stop_step, got {start_step}, {stop_step}")
        self.n_frames, self.batch_size, self.seed = n_frames, batch_size, seed
        self.start_step, self.stop_step = start_step, stop_step
        self.rank, self.world_size = rank, world_size
        self.balanced = balanced
        if balanced:
            if commands is None or len(commands) != n_frames:
                raise ValueError("balanced sampling needs the command of every frame")
            cmds = np.asarray(commands)
            present = [int(c) for c in COMMANDS if (cmds == int(c)).any()]
            base, extra = divmod(batch_size, len(present))
            self._quota = {c: base + (1 if i < extra else 0) for i, c in enumerate(present)}
            self._streams = {c: _Stream(np.flatnonzero(cmds == c), seed, c) for c in present}
        else:
            self._uniform = _Stream(np.arange(n_frames), seed, _UNIFORM_STREAM)

    def indices(self, step: int) -> np.ndarray:
        """Frame indices of this rank's micro-batch at ``step``."""
        g = step * self.world_size + self.rank
        if not self.balanced:
            return self._uniform.take(g * self.batch_size, self.batch_size)
        return np.concatenate([s.take(g * self._quota[c], self._quota[c]) for c, s in self._streams.items()])

    def keys(self, step: int) -> list[tuple[int, int]]:
        """(frame index, augmentation seed) per sample of this rank's micro-batch at ``step``."""
        return [
            (int(i), derive_seed(self.seed, step, self.rank, k)) for k, i in enumerate(self.indices(step))
        ]

    def epoch(self, step: int) -> float:
        """Epochs of data seen (globally) after ``step`` steps."""
        return step * self.world_size * self.batch_size / self.n_frames

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        for step in range(self.start_step, self.stop_step):
            yield self.keys(step)

    def __len__(self) -> int:
        return self.stop_step - self.start_step
