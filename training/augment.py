"""CIL's image augmentations, cheap numpy versions (Codevilla et al. 2018 used imgaug).

CIL perturbed training frames with changes of brightness and contrast, Gaussian blur, additive
Gaussian noise, per-pixel dropout and coarse (rectangular) dropout, each applied with some
probability; the labels are unchanged. Here each operation works on one (88, 200, 3) uint8 frame
with an explicit ``numpy.random.Generator``, so the trainer can make every frame's augmentation a
function of (seed, step, position) and a resumed run sees the same pixels as an uninterrupted one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

_BLUR_RADIUS = 2  # [px] separable kernel of 5 taps: enough for sigma <= 1.5


@dataclass(frozen=True)
class AugmentConfig:
    """Probability of each operation per frame and its strength range."""

    p_brightness: float = 0.3
    brightness: float = 20.0  # [0..255 levels] add uniform(-b, b), per channel
    p_contrast: float = 0.3
    contrast: tuple[float, float] = (0.5, 1.5)  # multiply the deviation from the frame mean
    p_blur: float = 0.1
    blur_sigma: tuple[float, float] = (0.0, 1.5)  # [px]
    p_noise: float = 0.2
    noise_std: float = 0.05 * 255  # [levels] upper bound of the per-frame noise std
    p_dropout: float = 0.1
    dropout: float = 0.1  # upper bound of the share of pixels set to 0
    p_coarse_dropout: float = 0.1
    coarse_boxes: int = 3  # rectangles of up to 20 x 40 px set to 0

    def __post_init__(self) -> None:
        for name in (
            "p_brightness",
            "p_contrast",
            "p_blur",
            "p_noise",
            "p_dropout",
            "p_coarse_dropout",
            "dropout",
        ):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"AugmentConfig.{name} must be in [0, 1], got {v}")
        for name in ("contrast", "blur_sigma"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"AugmentConfig.{name} must be (lo, hi) with 0 <= lo <= hi, got {(lo, hi)}")
        if self.blur_sigma[1] > 1.5:
            raise ValueError(
                f"AugmentConfig.blur_sigma upper bound must be <= 1.5 px, got {self.blur_sigma[1]}"
            )
        if self.brightness < 0 or self.noise_std < 0 or self.coarse_boxes < 0:
            raise ValueError("AugmentConfig.brightness, noise_std and coarse_boxes must be >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    if sigma < 0.1:
        return img
    taps = np.exp(-0.5 * (np.arange(-_BLUR_RADIUS, _BLUR_RADIUS + 1) / sigma) ** 2)
    taps /= taps.sum()
    taps = taps.astype(np.float32)
    r, (h, w) = _BLUR_RADIUS, img.shape[:2]
    p = np.pad(img, ((r, r), (0, 0), (0, 0)), mode="edge")
    img = sum(t * p[k : k + h] for k, t in enumerate(taps))  # vertical pass
    p = np.pad(img, ((0, 0), (r, r), (0, 0)), mode="edge")
    return sum(t * p[:, k : k + w] for k, t in enumerate(taps))  # horizontal pass


def _coarse_dropout(img: np.ndarray, rng: np.random.Generator, boxes: int) -> None:
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(1, boxes + 1))):
        bh, bw = int(rng.integers(4, 21)), int(rng.integers(8, 41))
        y, x = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
        img[y : y + bh, x : x + bw] = 0.0


def augment(frame: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """A perturbed copy of one (88, 200, 3) uint8 frame; the expert label stays valid."""
    img = frame.astype(np.float32)
    if rng.random() < cfg.p_brightness:
        img += rng.uniform(-cfg.brightness, cfg.brightness, size=3).astype(np.float32)
    if rng.random() < cfg.p_contrast:
        mean = img.mean()
        img = (img - mean) * np.float32(rng.uniform(*cfg.contrast)) + mean
    if rng.random() < cfg.p_blur:
        img = _blur(img, float(rng.uniform(*cfg.blur_sigma)))
    if rng.random() < cfg.p_noise:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(rng.uniform(0.0, cfg.noise_std))
    if rng.random() < cfg.p_dropout:
        img[rng.random(img.shape[:2]) < rng.uniform(0.0, cfg.dropout)] = 0.0
    if cfg.coarse_boxes and rng.random() < cfg.p_coarse_dropout:
        _coarse_dropout(img, rng, cfg.coarse_boxes)
    return np.clip(img, 0, 255).astype(np.uint8)
