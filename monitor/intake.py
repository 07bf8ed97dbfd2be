"""What enters the monitor: the intake rules and filters the service and the replay both run.

- the *frame window* (the seed's D_B statistic an operator looks at) leaves out frames slower than
  ``frame_min_speed`` and frames identical to the same agent's previous one, and an agent over
  ``agent_share`` of a full window others feed too;
- the *passage monitor* sees every frame, marked repeated or not (``RepeatTracker``), and closes an
  agent's passage after ``gap_s`` of silence.

``IntakeRules`` holds these defaults once: ``sncm-serve``'s settings read them.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass


@dataclass(frozen=True)
class IntakeRules:
    """How served frames enter the monitor (the service's ``SNCM_MONITOR_*`` settings)."""

    frame_min_speed: float = 0.5  # [m/s] frames slower than this are left out of the frame window
    agent_share: float = 0.5  # most of a full window one agent may hold while others feed it (0.5..1)
    skip_repeats: bool = True  # a frame identical to its agent's previous one is one observation
    gap_s: float = 2.0  # [s] an agent silent this long has its open passage closed and judged
    max_agents: int = 1024  # agents whose last frame, counts and open passage are remembered

    def __post_init__(self) -> None:
        if not 0.5 <= self.agent_share <= 1:
            raise ValueError(
                f"agent_share must be in [0.5, 1] (below one half a window can freeze), got {self.agent_share}"
            )
        if self.frame_min_speed < 0 or self.gap_s <= 0 or self.max_agents < 1:
            raise ValueError(f"IntakeRules: bad frame_min_speed, gap_s or max_agents in {self}")


class RepeatTracker:
    """Per agent the digest of its previous frame (the most recent ``max_agents`` agents)."""

    def __init__(self, max_agents: int = IntakeRules.max_agents) -> None:
        self.max_agents = max_agents
        self._last: OrderedDict[str, object] = OrderedDict()

    def repeated(self, agent: str, digest) -> bool:
        """Whether ``digest`` repeats ``agent``'s previous frame; remembers it as the new previous."""
        same = self._last.get(agent) == digest
        self._last[agent] = digest
        self._last.move_to_end(agent)
        if len(self._last) > self.max_agents:
            self._last.popitem(last=False)
        return same
