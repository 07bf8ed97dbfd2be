"""The SNCM loss: CIL's weighted action MSE plus w_a times the navigation-command matching loss.

Matching (seed sec. 3.5, eq. 4): for each command c, the distribution y_c of the steering the
model outputs is compared with the prior x_c by the Bhattacharyya distance; the loss is the mean
over commands. y_c is built, as the seed's Fig. 5, from this step's outputs for c together with a
sample of earlier outputs held in c's memory unit (a FIFO, capacity 1000). A hard histogram has
no gradient, so every value is spread over the 200 bins by a Gaussian kernel (``soft_histogram``);
this batch's values carry the gradient, the memory sample is a constant. The prior is smoothed
by the same kernel before the comparison (``smooth_distribution``), so the loss is 0 when the
outputs follow the prior, whatever the bandwidth, instead of rewarding outputs narrower than it.

Decisions the seed leaves open (training/README.md says why):
- The memory sample is drawn *before* this step's values are pushed, so the current batch counts
  once (with gradient), not twice.
- A command absent from this step's (global) batch is left out of the mean: its distribution
  would be memory only, a constant that adds nothing to the gradient but dilutes it.
- Under DDP every rank sees the whole global batch's values (gathered, detached) so y_c is the
  global batch's; each rank's own values carry its gradient, and the matching term is scaled by
  the world size before backward because DDP averages gradients over ranks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch

from sncm.commands import COMMAND_NAMES, COMMANDS, N_COMMANDS
from sncm.frame import STEER
from sncm.steering import BC_FLOOR, BIN_CENTERS, N_BINS

ACTION_WEIGHTS = (0.5, 0.45, 0.05)  # CIL: steer, throttle, brake
MEMORY_CAPACITY = 1000  # [samples] per command (seed sec. 4.1)
MEMORY_SAMPLE = 64  # [samples] drawn from each unit per step: "a batch of data" (seed Fig. 5)
BANDWIDTH = 0.02  # [steer units] kernel std = 2 bins; training/README.md "Kernel"
MATCHING_WEIGHT = 0.1  # w_a; training/README.md "Choosing w_a"
MATCHING_PASSES = (
    "clean",
    "dropout",
)  # which outputs the matching term sees (training/README.md "Matching pass")
CIL_SPEED_WEIGHT = 0.05  # CIL's loss weight of the speed-prediction head (0.95 on the branches)
_SQRT_EPS = 1e-30  # keeps d sqrt(p*y) finite where y underflows to 0 (float64)

Gather = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class LossConfig:
    """Weights and memory of the SNCM loss; ``matching_weight = 0`` is plain CIL."""

    matching_weight: float = MATCHING_WEIGHT  # w_a in total = action + w_a * matching
    memory_capacity: int = MEMORY_CAPACITY  # [samples] per command unit
    memory_sample_size: int = MEMORY_SAMPLE  # [samples] drawn from each unit per step
    bandwidth: float = BANDWIDTH  # [steer units] std of the soft-histogram kernel
    action_weights: tuple[float, float, float] = ACTION_WEIGHTS
    # "clean": the matching term (and the memory units) see a dropout-free pass of the FC stack, the
    # outputs the deployed policy gives; "dropout": the train-mode outputs the action loss sees.
    matching_pass: str = "clean"
    speed_weight: float = (
        CIL_SPEED_WEIGHT  # weight of the speed head's MSE (only with ModelConfig.speed_head)
    )

    def __post_init__(self) -> None:
        if not self.matching_weight >= 0:
            raise ValueError(f"LossConfig.matching_weight must be >= 0, got {self.matching_weight}")
        if self.memory_capacity < 1:
            raise ValueError(f"LossConfig.memory_capacity must be >= 1, got {self.memory_capacity}")
        if self.memory_sample_size < 0:
            raise ValueError(f"LossConfig.memory_sample_size must be >= 0, got {self.memory_sample_size}")
        if not 0 < self.bandwidth <= 0.5:
            raise ValueError(f"LossConfig.bandwidth must be in (0, 0.5] steer units, got {self.bandwidth}")
        w = tuple(self.action_weights)
        if len(w) != 3 or min(w) < 0 or sum(w) <= 0:
            raise ValueError(f"LossConfig.action_weights must be 3 non-negative numbers, not all 0, got {w}")
        object.__setattr__(self, "action_weights", tuple(float(x) for x in w))
        if self.matching_pass not in MATCHING_PASSES:
            raise ValueError(
                f"LossConfig.matching_pass must be one of {', '.join(MATCHING_PASSES)}, got {self.matching_pass!r}"
            )
        if not self.speed_weight >= 0:
            raise ValueError(f"LossConfig.speed_weight must be >= 0, got {self.speed_weight}")

    def to_dict(self) -> dict:
        return asdict(self)


class MemoryUnit:
    """A FIFO of detached steering values (float32); past ``capacity`` the oldest are dropped."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"memory capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.values = torch.empty(0, dtype=torch.float32)  # oldest first

    def __len__(self) -> int:
        return int(self.values.numel())

    def push(self, values: torch.Tensor) -> None:
        new = values.detach().to("cpu", torch.float32).reshape(-1)
        self.values = torch.cat([self.values, new])[-self.capacity :]

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``n`` values drawn without replacement (all of them when the unit holds fewer)."""
        if n >= len(self):
            return self.values.clone()
        return self.values[torch.randperm(len(self), generator=generator)[:n]]


class MemoryBank:
    """The four memory units, one per command (branch index order)."""

    def __init__(self, capacity: int = MEMORY_CAPACITY) -> None:
        self.capacity = capacity
        self.units = [MemoryUnit(capacity) for _ in range(N_COMMANDS)]

    def __getitem__(self, command: int) -> MemoryUnit:
        return self.units[int(command)]

    def push(self, steer: torch.Tensor, command: torch.Tensor) -> None:
        """File each value under its command, in batch order."""
        steer, command = steer.detach().cpu(), command.detach().cpu()
        for c in COMMANDS:
            self.units[c].push(steer[command == int(c)])

    def state_dict(self) -> dict:
        return {
            "capacity": self.capacity,
            "units": {n: u.values.clone() for n, u in zip(COMMAND_NAMES, self.units, strict=True)},
        }

    def load_state_dict(self, state: dict) -> None:
        self.capacity = int(state["capacity"])
        for name, unit in zip(COMMAND_NAMES, self.units, strict=True):
            unit.capacity = self.capacity
            unit.values = state["units"][name].to(torch.float32).reshape(-1)[-self.capacity :].clone()


def _kernel(x: torch.Tensor, bandwidth: float) -> torch.Tensor:
    centres = torch.as_tensor(BIN_CENTERS, dtype=torch.float64, device=x.device)
    d = x.to(torch.float64).reshape(-1, 1) - centres  # (n, 200)
    return torch.softmax(-0.5 * (d / bandwidth) ** 2, dim=1)  # each row sums to 1


def smooth_distribution(p: torch.Tensor, bandwidth: float = BANDWIDTH) -> torch.Tensor:
    """A (..., 200) distribution as the soft histogram sees it: each bin's mass spread by the kernel.

    Equals the soft histogram of values sitting at the bin centres with frequencies ``p``.
    """
    centres = torch.as_tensor(BIN_CENTERS, dtype=torch.float64, device=p.device)
    return p.to(torch.float64) @ _kernel(centres, bandwidth)  # (..., 200) @ (200, 200)


def soft_histogram(steer: torch.Tensor, bandwidth: float = BANDWIDTH) -> torch.Tensor:
    """Kernel mass per bin: (n,) -> (200,) float64 summing to n; differentiable in ``steer``.

    Each value spreads one unit of mass over the bins by a Gaussian of std ``bandwidth`` centred
    on it, normalised over the bins (a softmax), so mass near the range ends is not lost. As the
    bandwidth shrinks this becomes the hard histogram: all mass in the value's own bin.
    """
    return _kernel(steer, bandwidth).sum(dim=0)  # (n,) -> (n, 200) -> (200,)


def bhattacharyya_distance(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """D_B = -ln BC over the last axis, BC clipped to [BC_FLOOR, 1] (torch twin of ``sncm.steering``)."""
    bc = torch.sqrt(p * q + _SQRT_EPS).sum(dim=-1)
    return -torch.log(bc.clamp(BC_FLOOR, 1.0))


def action_loss(pred: torch.Tensor, target: torch.Tensor, weights=ACTION_WEIGHTS) -> torch.Tensor:
    """CIL's weighted MSE: mean over samples of sum_k w_k (pred_k - target_k)^2; (B, 3) -> ()."""
    w = torch.as_tensor(weights, dtype=pred.dtype, device=pred.device)
    return ((pred - target) ** 2 * w).sum(dim=1).mean()


@dataclass
class LossOutput:
    """``total`` is what to backpropagate; the rest are detached, for logging."""

    total: torch.Tensor
    action: torch.Tensor
    matching: torch.Tensor
    per_command: torch.Tensor  # (4,) D_B per command, NaN where absent from the batch
    speed: torch.Tensor | None = None  # the speed head's MSE (normalised speed), when there is one


def _identity(t: torch.Tensor) -> torch.Tensor:
    return t


class SNCMLoss:
    """Action + w_a * matching, with the memory bank it feeds (its state goes in checkpoints)."""

    def __init__(
        self, cfg: LossConfig, priors: torch.Tensor, *, gather: Gather = _identity, world_size: int = 1
    ):
        if tuple(priors.shape) != (N_COMMANDS, N_BINS):
            raise ValueError(f"priors must be ({N_COMMANDS}, {N_BINS}), got {tuple(priors.shape)}")
        self.cfg = cfg
        self.priors = priors.to(torch.float64)
        self.target = smooth_distribution(
            self.priors, cfg.bandwidth
        )  # (4, 200) what outputs are compared with
        self.memory = MemoryBank(cfg.memory_capacity)
        self.gather, self.world_size = gather, world_size

    def matching(self, steer: torch.Tensor, command: torch.Tensor, generator: torch.Generator):
        """Mean D_B over the commands in the global batch, and D_B per command (NaN if absent).

        Pushes the global batch's values into the memory units afterwards.
        """
        all_steer, all_cmd = self.gather(steer.detach()), self.gather(command)
        h = self.cfg.bandwidth
        per_command = torch.full((N_COMMANDS,), float("nan"), dtype=torch.float64)
        terms = []
        for c in COMMANDS:
            glob = all_steer[all_cmd == int(c)]
            if glob.numel() == 0:
                continue
            mem = self.memory[c].sample(self.cfg.memory_sample_size, generator)
            own = soft_histogram(steer[command == int(c)], h)  # grad flows through these values only
            mass = own + (soft_histogram(glob, h) - own.detach()) + soft_histogram(mem.to(steer.device), h)
            d = bhattacharyya_distance(self.target[c].to(mass.device), mass / (glob.numel() + mem.numel()))
            terms.append(d)
            per_command[c] = d.detach().cpu()
        self.memory.push(all_steer, all_cmd)
        return torch.stack(terms).mean(), per_command

    def __call__(
        self,
        pred: torch.Tensor,
        target: torch.Tensor,
        command: torch.Tensor,
        generator: torch.Generator,
        *,
        match_pred: torch.Tensor | None = None,
        speed_pred: torch.Tensor | None = None,
        speed_target: torch.Tensor | None = None,
    ):
        """pred, target (B, 3) on the commanded branch; command (B,) branch indices -> ``LossOutput``.

        ``match_pred`` (B, 3): the outputs the matching term sees (a dropout-free pass); ``pred`` when
        None. ``speed_pred``, ``speed_target`` (B, 1), both normalised: the speed head's MSE is added
        with ``speed_weight``. Everything is computed in float32 whatever the model's precision.
        """
        pred, target = pred.float(), target.float()
        act = action_loss(pred, target, self.cfg.action_weights)
        w = self.cfg.matching_weight
        steer = (pred if match_pred is None else match_pred.float())[:, STEER]
        with torch.set_grad_enabled(w > 0 and torch.is_grad_enabled()):
            match, per_command = self.matching(steer, command, generator)
        # DDP averages gradients over ranks; the matching term is global, so undo that average.
        total = act + (w * self.world_size) * match.to(act.dtype) if w > 0 else act
        speed = None
        if speed_pred is not None and speed_target is not None:
            speed = ((speed_pred.float() - speed_target.float()) ** 2).mean()
            total = total + self.cfg.speed_weight * speed
            speed = speed.detach()
        return LossOutput(total, act.detach(), match.detach(), per_command, speed)
