"""The frame window: the seed's per-command steering histogram against the prior, and its D_B.

It is what an operator looks at (the dashboard's live histogram); its threshold (the exporter's
calibration on the model's own validation outputs) is shown, and ``distance_above_threshold`` says
whether D_B exceeds it, but it decides nothing: the verdict is the passages'.

Each command's window holds the bins of the last N served steers (N = the manifest's memory
capacity) and their counts, plus the running sum S = sum_i sqrt(c_i q_i) over bins, where q is the
prior. Adding or evicting one steer changes one count, so S moves by sqrt(q_b)(sqrt(c+1) - sqrt(c)):
O(1) per request. The Bhattacharyya coefficient of the normalised window is then S / sqrt(n), and
D_B = -ln BC as ``sncm.steering`` defines it (same floor). S is recomputed exactly once per N adds
so float error cannot build up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sncm.commands import N_COMMANDS
from sncm.steering import BC_FLOOR, BIN_CENTERS, N_BINS

ANONYMOUS = "anonymous"  # the agent of frames sent without an agent_id


def consistency_table(priors: np.ndarray) -> np.ndarray:
    """(200, 4) P(command | steer bin) under the priors (4, 200), with equal prior odds per command.

    Equal odds because the service must not assume the traffic mix of the training set; a bin no
    prior covers gives each command 1/4.
    """
    p = np.asarray(priors, dtype=np.float64).T  # (200, 4)
    total = p.sum(axis=1, keepdims=True)
    return np.where(total > 0, p / np.where(total > 0, total, 1.0), 1.0 / N_COMMANDS)


@dataclass
class CommandWindow:
    """One command's FIFO of steer bins with its counts and running sum S (see the module doc)."""

    prior: np.ndarray  # (200,) sums to 1
    capacity: int  # N [samples]
    threshold: float  # D_B above which the command drifts
    min_samples: int  # no verdict below this many samples
    agent_share: float = 1.0  # most of the window one agent may hold while others are in it
    _ring: list[int] = field(init=False, repr=False)
    _ring_agent: list[str] = field(init=False, repr=False)
    _agents: dict[str, int] = field(init=False, repr=False)  # agent -> samples it holds in the window
    _counts: list[int] = field(init=False, repr=False)
    _sqrt_q: list[float] = field(init=False, repr=False)
    _sqrt_n: list[float] = field(init=False, repr=False)
    _head: int = field(default=0, init=False)
    _size: int = field(default=0, init=False)
    _s: float = field(default=0.0, init=False)
    _adds_since_exact: int = field(default=0, init=False)
    served: int = field(default=0, init=False)  # since the last reset

    def __post_init__(self) -> None:
        if self.capacity <= 0:
            raise ValueError(f"CommandWindow.capacity must be > 0, got {self.capacity}")
        if self.prior.shape != (N_BINS,):
            raise ValueError(f"CommandWindow.prior must have {N_BINS} bins, got {self.prior.shape}")
        self._ring = [0] * self.capacity
        self._ring_agent = [""] * self.capacity
        self._agents = {}
        self._cap = max(1, int(self.agent_share * self.capacity))
        self._counts = [0] * N_BINS
        self._sqrt_q = np.sqrt(self.prior).tolist()
        self._sqrt_n = np.sqrt(np.arange(self.capacity + 2, dtype=np.float64)).tolist()

    @property
    def size(self) -> int:
        return self._size

    def over_share(self, agent: str) -> bool:
        """True when ``agent``'s sample must not enter: the window is full, other agents are in it,
        and ``agent`` holds more than its share. Below capacity nothing is refused (the window
        fills); a lone agent is never refused; and with a share of at least one half at most one
        agent can be over it, so some agent can always add and the window never freezes."""
        if self._size < self.capacity:
            return False
        return self._cap < self.held(agent) < self._size

    def add(self, b: int, agent: str = ANONYMOUS) -> None:
        """Record one served steer's bin, evicting the oldest when the window is full."""
        if self._size == self.capacity:
            old = self._ring[self._head]
            c = self._counts[old]
            self._s += self._sqrt_q[old] * (self._sqrt_n[c - 1] - self._sqrt_n[c])
            self._counts[old] = c - 1
            gone = self._ring_agent[self._head]
            left = self._agents[gone] - 1
            if left:
                self._agents[gone] = left
            else:
                del self._agents[gone]
        else:
            self._size += 1
        self._agents[agent] = self._agents.get(agent, 0) + 1
        self._ring_agent[self._head] = agent
        c = self._counts[b]
        self._s += self._sqrt_q[b] * (self._sqrt_n[c + 1] - self._sqrt_n[c])
        self._counts[b] = c + 1
        self._ring[self._head] = b
        self._head = (self._head + 1) % self.capacity
        self.served += 1
        self._adds_since_exact += 1
        if self._adds_since_exact >= self.capacity:
            self._s = self.exact_sum()

    def agents(self) -> dict[str, int]:
        """Samples each agent holds in the window."""
        return dict(self._agents)

    def held(self, agent: str) -> int:
        """Samples ``agent`` holds in the window."""
        return self._agents.get(agent, 0)

    def exact_sum(self) -> float:
        """S computed from the counts (what the running sum tracks)."""
        counts = np.asarray(self._counts, dtype=np.float64)
        self._adds_since_exact = 0
        return float(np.sqrt(counts * self.prior).sum())

    def distance(self) -> float | None:
        """D_B(window histogram, prior), or ``None`` with no samples."""
        if self._size == 0:
            return None
        bc = max(self._s, 0.0) / self._sqrt_n[self._size]
        return -math.log(max(bc, BC_FLOOR))

    def drifting(self) -> bool:
        d = self.distance()
        return d is not None and self._size >= self.min_samples and d > self.threshold

    def histogram(self) -> np.ndarray:
        """The window's normalised 200-bin histogram (zeros when empty)."""
        counts = np.asarray(self._counts, dtype=np.float64)
        return counts / self._size if self._size else counts

    def mean_steer(self) -> float | None:
        if self._size == 0:
            return None
        return float(np.dot(self.histogram(), BIN_CENTERS))
