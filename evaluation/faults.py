"""Camera faults put between the simulator and the service, for the monitor's evaluation.

Each fault maps the frame the simulator rendered (88, 200, 3) uint8 RGB to the frame the policy is
sent; what it does to command following is measured by driving the junction test through it, so
the evaluation knows whether the monitor should flag it.

- ``blur``: a 9 x 9 box blur (a defocused or wet lens);
- ``blackout``: every pixel 0 (a dead camera that still sends frames);
- ``frozen``: the first frame of each episode after the onset, repeated (a stuck capture pipeline);
- ``exposure``: pixel values x 2, clipped (over-exposure);
- ``shift``: the image moved 20 px (10 % of the width) to the right, the left edge repeated (a camera
  yawed by about 10 degrees);
- ``occlusion``: the left 35 % of the image dark grey (dirt or a sticker on the lens);
- ``noise``: Gaussian noise of sd 30 grey levels per pixel and channel, drawn from a generator seeded
  at each episode start (a failing sensor or gain turned up at night; added 2026-12-20 for the second
  held-out part);
- ``darken``: pixel values x 0.35 (under-exposure, a dusk the camera does not adapt to; likewise);
- ``pixelate``: every 4th pixel of every 4th row, blown up to 4 x 4 blocks (a low-resolution or
  low-bitrate stream; added for the third held-out part);
- ``tilt``: the picture moved up 12 rows, the bottom row repeated (the camera pitched down; likewise);
- ``bgr``: the red and blue channels swapped (frames handed over in OpenCV's BGR order; added
  2026-12-21 for the fourth held-out part);
- ``lag``: the frame from 5 steps (0.5 s) before (a capture pipeline that lags; its first frames
  repeat the episode's first one; likewise).
"""

from __future__ import annotations

import numpy as np

FAULTS = (
    "blur",
    "blackout",
    "frozen",
    "exposure",
    "shift",
    "occlusion",
    "noise",
    "darken",
    "pixelate",
    "tilt",
    "bgr",
    "lag",
)
LAG_FRAMES = 5  # ``lag``: how many steps behind the frame the policy gets is


def _box_blur(frame: np.ndarray, k: int = 9) -> np.ndarray:
    f = frame.astype(np.float32)
    pad = k // 2
    for axis in (0, 1):
        widths = [(0, 0)] * 3
        widths[axis] = (pad + 1, pad)
        c = np.cumsum(np.pad(f, widths, mode="edge"), axis=axis)
        hi = np.take(c, np.arange(k, c.shape[axis]), axis=axis)
        lo = np.take(c, np.arange(0, c.shape[axis] - k), axis=axis)
        f = (hi - lo) / k
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)


class CameraFault:
    """``fault(frame)`` -> the frame the policy gets; ``begin()`` at each episode start."""

    def __init__(self, kind: str) -> None:
        if kind not in FAULTS:
            raise ValueError(f"unknown camera fault {kind!r}; one of {', '.join(FAULTS)}")
        self.kind = kind
        self._held: np.ndarray | None = None
        self._past: list[np.ndarray] = []  # ``lag``: the last LAG_FRAMES + 1 frames of the episode
        self._episodes = 0
        self._rng = np.random.default_rng(0)

    def begin(self) -> None:
        self._held = None
        self._past = []
        self._rng = np.random.default_rng(self._episodes)  # the same noise for the same episode order
        self._episodes += 1

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        k = self.kind
        if k == "blur":
            return _box_blur(frame)
        if k == "blackout":
            return np.zeros_like(frame)
        if k == "frozen":
            if self._held is None:
                self._held = frame.copy()
            return self._held
        if k == "exposure":
            return np.clip(frame.astype(np.uint16) * 2, 0, 255).astype(np.uint8)
        if k == "shift":
            out = np.empty_like(frame)
            out[:, 20:] = frame[:, :-20]
            out[:, :20] = frame[:, :1]
            return out
        if k == "noise":
            noisy = frame.astype(np.float32) + self._rng.normal(0.0, 30.0, frame.shape).astype(np.float32)
            return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        if k == "darken":
            return np.rint(frame.astype(np.float32) * 0.35).astype(np.uint8)
        if k == "pixelate":  # a quarter of the resolution, blown up again (a low-bitrate stream)
            small = frame[::4, ::4]
            return np.repeat(np.repeat(small, 4, axis=0), 4, axis=1)[: frame.shape[0], : frame.shape[1]]
        if k == "bgr":
            return np.ascontiguousarray(frame[:, :, ::-1])
        if k == "lag":
            self._past.append(frame.copy())
            if len(self._past) > LAG_FRAMES + 1:
                self._past.pop(0)
            return self._past[0]
        if k == "tilt":  # the camera pitched down: the picture moves up 12 rows, the bottom row repeated
            out = np.empty_like(frame)
            out[:-12] = frame[12:]
            out[-12:] = frame[-1:]
            return out
        out = frame.copy()  # occlusion
        out[:, : int(0.35 * frame.shape[1])] = 40
        return out
