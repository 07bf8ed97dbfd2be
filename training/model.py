"""The seed paper's multi-branch CNN, readable in one sitting.

Perception (backbone + speed) runs once per frame; four command branches map its features to
bounded actions. Normalisation (uint8 HWC -> float CHW / 255, speed / 25 m/s) happens inside
``Perception`` so the exported graph takes raw frames, as docs/architecture.md's bundle contract says.

Dropout is set per layer group and defaults to CIL's released network (Codevilla et al. 2018,
``imitation_learning_network.py``: keep-probabilities 1.0 for the convs, 0.7 for the two image FC
layers, 0.5 for the speed FCs and the join layer, and 0.5 / 1.0 in each branch), so no dropout sits
right before an output layer. CIL's speed-prediction head (``speed_head``: image features -> speed)
is an option; it is a training aid only and is never exported.

Training calls ``forward_train``: the convolutions run once and the fully connected stack twice,
with and without dropout, so the matching loss can see the outputs the deployed (eval-mode) policy
would give while the action loss keeps dropout's regularisation.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
from torch import nn

from sncm.commands import N_COMMANDS
from sncm.frame import FRAME_HEIGHT, FRAME_WIDTH, MAX_SPEED_MS

# CIL's released network, as drop probabilities (1 - keep).
CIL_DROPOUT_IMAGE_FC = 0.3
CIL_DROPOUT_SPEED_FC = 0.5
CIL_DROPOUT_JOIN = 0.5
CIL_DROPOUT_BRANCH = (0.5, 0.0)  # after the branch's first and second FC; none before the output


@dataclass(frozen=True)
class ModelConfig:
    """Architecture knobs; saved in every checkpoint and carried into the bundle manifest."""

    feature_dim: int = 512  # F: perception output, branch input
    batch_norm: bool = True  # CIL's conv blocks use batch norm
    dropout_conv: float = 0.0  # after each conv block (CIL: none)
    dropout_image_fc: float = CIL_DROPOUT_IMAGE_FC  # after each of the two image FC layers
    dropout_speed_fc: float = CIL_DROPOUT_SPEED_FC  # after each of the two speed FC layers
    dropout_join: float = CIL_DROPOUT_JOIN  # after the layer joining image and speed
    dropout_branch: tuple[float, float] = (
        CIL_DROPOUT_BRANCH  # after each branch FC (the output layer has none)
    )
    speed_head: bool = False  # CIL's fifth head: predict the speed from the image features (training aid)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dropout_branch", tuple(float(p) for p in self.dropout_branch))
        if self.feature_dim <= 0:
            raise ValueError(f"ModelConfig.feature_dim must be > 0, got {self.feature_dim}")
        if len(self.dropout_branch) != 2:
            raise ValueError(
                f"ModelConfig.dropout_branch must be two probabilities, got {self.dropout_branch}"
            )
        for name in ("dropout_conv", "dropout_image_fc", "dropout_speed_fc", "dropout_join"):
            p = getattr(self, name)
            if not 0.0 <= p < 1.0:
                raise ValueError(f"ModelConfig.{name} must be in [0, 1), got {p}")
        if not all(0.0 <= p < 1.0 for p in self.dropout_branch):
            raise ValueError(f"ModelConfig.dropout_branch must be in [0, 1), got {self.dropout_branch}")

    @classmethod
    def no_dropout(cls, **kw) -> ModelConfig:
        """Every dropout off (tests that need a split-invariant forward pass)."""
        return cls(
            dropout_image_fc=0.0, dropout_speed_fc=0.0, dropout_join=0.0, dropout_branch=(0.0, 0.0), **kw
        )

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        """From a checkpoint's dict; a pre-0.2 checkpoint's single ``dropout`` applied everywhere but the convs."""
        d = dict(d)
        if "dropout" in d:
            p = float(d.pop("dropout"))
            d = {
                "dropout_image_fc": p,
                "dropout_speed_fc": p,
                "dropout_join": p,
                "dropout_branch": (p, p),
                **d,
            }
        return cls(**d)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dropout_branch"] = list(self.dropout_branch)
        return d


def _fc(n_in: int, n_out: int, dropout: float) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_out), nn.ReLU(inplace=True), nn.Dropout(dropout))


def _conv(n_in: int, n_out: int, k: int, stride: int, bn: bool, dropout: float) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(n_in, n_out, k, stride=stride, padding=k // 2)]
    if bn:
        layers.append(nn.BatchNorm2d(n_out))
    layers += [nn.ReLU(inplace=True), nn.MaxPool2d(2)]
    if dropout:
        layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


@contextmanager
def dropout_off(module: nn.Module):
    """Every ``nn.Dropout`` inside ``module`` in eval mode for the block (the rest keeps its mode)."""
    drops = [m for m in module.modules() if isinstance(m, nn.Dropout) and m.training]
    for m in drops:
        m.eval()
    try:
        yield
    finally:
        for m in drops:
            m.train()


class Perception(nn.Module):
    """Frame + speed -> features. conv 32@5x5/2, 64/128/256 @3x3/1, each with a 2x2 max-pool."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        bn, pc = cfg.batch_norm, cfg.dropout_conv
        self.backbone = nn.Sequential(
            _conv(3, 32, 5, 2, bn, pc),
            _conv(32, 64, 3, 1, bn, pc),
            _conv(64, 128, 3, 1, bn, pc),
            _conv(128, 256, 3, 1, bn, pc),
        )
        self.flat_dim = (
            256 * (FRAME_HEIGHT // 2 // 2 // 2 // 2 // 2) * (FRAME_WIDTH // 2 // 2 // 2 // 2 // 2)
        )  # 3072
        pi, ps = cfg.dropout_image_fc, cfg.dropout_speed_fc
        self.image_fc = nn.Sequential(_fc(self.flat_dim, 512, pi), _fc(512, 512, pi))
        self.speed_fc = nn.Sequential(_fc(1, 128, ps), _fc(128, 128, ps))
        self.join = _fc(512 + 128, cfg.feature_dim, cfg.dropout_join)

    def conv_features(self, image: torch.Tensor) -> torch.Tensor:
        x = image.permute(0, 3, 1, 2).float() / 255.0  # (B, 88, 200, 3) uint8 -> (B, 3, 88, 200)
        return self.backbone(x).flatten(1)  # -> (B, 3072)

    def head(self, conv: torch.Tensor, speed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Conv features and speed -> (features (B, F), image features (B, 512))."""
        x = self.image_fc(conv)  # (B, 3072) -> (B, 512)
        v = self.speed_fc(speed.float() / MAX_SPEED_MS)  # (B, 1) m/s -> (B, 128)
        return self.join(torch.cat([x, v], dim=1)), x

    def forward(self, image: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv_features(image), speed)[0]  # -> (B, F)


class Branch(nn.Module):
    """Features -> (steer, throttle, brake): three FC layers (256, 256, 3), bounded outputs."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        p1, p2 = cfg.dropout_branch
        self.body = nn.Sequential(_fc(cfg.feature_dim, 256, p1), _fc(256, 256, p2))
        self.out = nn.Linear(256, 3)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        raw = self.out(self.body(features))  # (B, F) -> (B, 3)
        steer = torch.tanh(raw[:, :1])  # [-1, 1], negative = left
        pedals = torch.sigmoid(raw[:, 1:])  # throttle, brake in [0, 1]
        return torch.cat([steer, pedals], dim=1)


class SpeedHead(nn.Module):
    """CIL's speed prediction: image features (B, 512) -> speed / MAX_SPEED_MS (B, 1)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        p1, p2 = cfg.dropout_branch
        self.net = nn.Sequential(_fc(512, 256, p1), _fc(256, 256, p2), nn.Linear(256, 1))

    def forward(self, image_features: torch.Tensor) -> torch.Tensor:
        return self.net(image_features)


class TrainOutputs(NamedTuple):
    """What one training forward pass gives the loss (all (B, ...) on the commanded branch)."""

    action: torch.Tensor  # (B, 3) with dropout: the action loss's input
    clean: torch.Tensor | None  # (B, 3) the same without dropout (with gradient), or None when not asked
    speed: torch.Tensor | None  # (B, 1) predicted speed / MAX_SPEED_MS, or None without a speed head


class SNCMPolicy(nn.Module):
    """Perception shared by four command branches (branch index = CIL code - 2)."""

    def __init__(self, cfg: ModelConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or ModelConfig()
        self.perception = Perception(self.cfg)
        self.branches = nn.ModuleList(Branch(self.cfg) for _ in range(N_COMMANDS))
        self.speed_head = SpeedHead(self.cfg) if self.cfg.speed_head else None

    def _branches(self, f: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
        all_actions = torch.stack([b(f) for b in self.branches], dim=1)  # (B, 4, 3)
        idx = command.long().view(-1, 1, 1).expand(-1, 1, 3)
        return all_actions.gather(1, idx).squeeze(1)

    def forward_all(self, image: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """Every branch's action: (B, 88, 200, 3), (B, 1) -> (B, 4, 3)."""
        f = self.perception(image, speed)
        return torch.stack([b(f) for b in self.branches], dim=1)

    def forward(
        self,
        image: torch.Tensor,
        speed: torch.Tensor,
        command: torch.Tensor,
        *,
        clean: bool | None = None,
        clean_grad: bool = True,
    ):
        """The action of each sample's commanded branch: command (B,) branch indices -> (B, 3).

        With ``clean`` set (True or False) it is ``forward_train`` instead: the training outputs
        (going through ``forward`` keeps DDP's gradient hooks in the loop)."""
        if clean is not None:
            return self.forward_train(image, speed, command, clean=clean, clean_grad=clean_grad)
        return self._branches(self.perception(image, speed), command)

    def forward_train(
        self,
        image: torch.Tensor,
        speed: torch.Tensor,
        command: torch.Tensor,
        *,
        clean: bool,
        clean_grad: bool = True,
    ) -> TrainOutputs:
        """Convs once; the FC stack with dropout and, if ``clean``, again without it (same weights; with
        gradient unless ``clean_grad`` is False, e.g. when the clean outputs are only logged)."""
        conv = self.perception.conv_features(image)
        f, img = self.perception.head(conv, speed)
        action = self._branches(f, command)
        clean_action = None
        if clean:
            with dropout_off(self), torch.set_grad_enabled(clean_grad and torch.is_grad_enabled()):
                f0, _ = self.perception.head(conv, speed)
                clean_action = self._branches(f0, command)
        pred_speed = self.speed_head(img) if self.speed_head is not None else None
        return TrainOutputs(action, clean_action, pred_speed)
