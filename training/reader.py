"""Lazy reader of CIL HDF5 folders, numpy + h5py only (no torch), so any part may import it.

``CILIndex`` maps a global frame index to (file, row) from the files' *shapes* alone; frames are
read one at a time through h5py handles opened lazily in the process that reads (a DataLoader
worker opens its own: HDF5 handles must not cross a fork). Targets (22 KB a file, 0.2 % of the
data) are read only when asked for: ``targets()`` for command-balanced sampling and quirk counts,
``read_steer_by_command`` for the priors.

What the real set holds and how it is handled (docs/architecture.md "CIL dataset"):
- speeds (column 10, km/h) below 0 or above 90 km/h: clamped to [0, 25] m/s and counted;
- command 0 (REACH_GOAL): mapped to follow_lane, counted;
- noise-injection frames (column 25): kept, with the clean expert action (columns 0-2);
- a file that cannot be opened, lacks ``rgb``/``targets`` or is wrongly shaped: ``DatasetError``
  naming the file, or with ``skip_bad_files`` skipped and listed in ``CILIndex.skipped``.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sncm import cil
from sncm.commands import COMMANDS, Command, from_cil_code
from sncm.errors import DatasetError, UnknownCommandError
from sncm.frame import FRAME_SHAPE, cil_speed_to_ms

__all__ = [
    "BadFile",
    "CILIndex",
    "TargetsTable",
    "decode_targets",
    "find_cil_files",
    "inspect_file",
    "read_steer_by_command",
]

DEFAULT_MAX_OPEN_FILES = 32  # h5py handles kept open per process (LRU); the real set has ~2300 files


@dataclass(frozen=True)
class BadFile:
    """A file left out of an index because it could not be used, and why."""

    path: Path
    reason: str


def find_cil_files(root: str | Path) -> list[Path]:
    """Every ``data_*.h5`` under ``root`` (recursive), sorted by path; ``root`` may be one file."""
    root = Path(root)
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise DatasetError("no such file or folder", where=str(root))
    files = sorted(p for p in root.rglob(cil.FILE_GLOB) if p.is_file())
    if not files:
        raise DatasetError(f"no {cil.FILE_GLOB} files found (searched recursively)", where=str(root))
    return files


def inspect_file(path: Path) -> int:
    """Check one file's datasets and shapes (no frame data is read); return its frame count."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            for key in (cil.RGB_KEY, cil.TARGETS_KEY):
                if key not in f or not isinstance(f[key], h5py.Dataset):
                    raise DatasetError(f"missing dataset {key!r} (has {sorted(f.keys())})", where=str(path))
            rgb, targets = f[cil.RGB_KEY], f[cil.TARGETS_KEY]
            if rgb.ndim != 4 or tuple(rgb.shape[1:]) != FRAME_SHAPE or rgb.dtype != np.uint8:
                raise DatasetError(
                    f"rgb must be (N, {', '.join(map(str, FRAME_SHAPE))}) uint8, got {rgb.shape} {rgb.dtype}",
                    where=str(path),
                )
            n = rgb.shape[0]
            if targets.shape != (n, cil.N_TARGETS) or targets.dtype.kind != "f":
                raise DatasetError(
                    f"targets must be ({n}, {cil.N_TARGETS}) float to match rgb, got {targets.shape} {targets.dtype}",
                    where=str(path),
                )
            if n == 0:
                raise DatasetError("file holds no frames", where=str(path))
            return int(n)
    except DatasetError:
        raise
    except (OSError, KeyError, ValueError) as exc:  # h5py raises OSError for corrupt/truncated files
        raise DatasetError(f"cannot read as HDF5 (corrupt or truncated?): {exc}", where=str(path)) from None


def _command_indices(codes: np.ndarray, where: str) -> np.ndarray:
    """Branch index per row from CIL codes, through ``sncm.commands.from_cil_code`` (0 -> follow_lane)."""
    out = np.empty(len(codes), dtype=np.int64)
    for code in np.unique(codes):
        try:
            cmd = from_cil_code(float(code))
        except UnknownCommandError as exc:
            row = int(np.flatnonzero(codes == code)[0])
            raise DatasetError(f"row {row}: {exc.message}", where=where) from None
        out[codes == code] = int(cmd)
    return out


def decode_targets(targets: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(N, 28) CIL targets -> speed m/s (N,), branch index (N,), expert action (N, 3), clamped count.

    The action is the clean expert's (columns 0-2), never the noise columns 5-7.
    """
    t = np.asarray(targets, dtype=np.float32).reshape(-1, cil.N_TARGETS)
    speed, n_clamped = cil_speed_to_ms(t[:, cil.SPEED_KMH])
    command = _command_indices(t[:, cil.COMMAND], where)
    action = np.ascontiguousarray(t[:, list(cil.EXPERT_ACTION)])
    return speed, command, action, n_clamped


@dataclass(frozen=True)
class TargetsTable:
    """Everything but the frames, for the whole index (row i = global frame i)."""

    speed: np.ndarray  # (N,) float32 [m/s], clamped to [0, 25]
    command: np.ndarray  # (N,) int64 branch index
    action: np.ndarray  # (N, 3) float32 expert steer, throttle, brake
    noise: np.ndarray  # (N,) bool: noise was being injected (kept, see module docstring)
    n_clamped_speed: int  # speeds that were negative, above 90 km/h or not finite
    n_reach_goal: int  # rows whose command was 0 (REACH_GOAL), now follow_lane

    def command_counts(self) -> dict[str, int]:
        return {c.label: int((self.command == int(c)).sum()) for c in COMMANDS}

    def summary(self) -> dict[str, int]:
        """Counts a trainer logs once: frames, per command, quirks."""
        return {
            "frames": int(len(self.command)),
            **{f"frames_{k}": v for k, v in self.command_counts().items()},
            "clamped_speeds": self.n_clamped_speed,
            "reach_goal_commands": self.n_reach_goal,
            "noise_frames": int(self.noise.sum()),
        }


class CILIndex:
    """Frames of a folder of CIL files, addressed by a global index, read lazily.

    ``CILIndex(root)`` inspects every file's shapes (no frame data). ``read(i)`` returns the raw
    frame and targets row of frame ``i``; ``targets()`` reads (once) the targets of every file.
    ``root`` may be several folders (a sequence): their files in the order given, each folder's
    sorted by path, so ``[data/a, data/b]`` indexes what ``data/`` alone would.
    """

    def __init__(
        self,
        root: str | Path | Sequence[str | Path],
        *,
        skip_bad_files: bool = False,
        max_open_files: int = DEFAULT_MAX_OPEN_FILES,
    ):
        if max_open_files < 1:
            raise ValueError(f"max_open_files must be >= 1, got {max_open_files}")
        self.roots = [Path(r) for r in root] if isinstance(root, list | tuple) else [Path(root)]
        if not self.roots:
            raise DatasetError("no data folder given", where="")
        self.root = self.roots[0]
        self.max_open_files = max_open_files
        self.skipped: list[BadFile] = []
        files, counts = [], []
        for path in [f for r in self.roots for f in find_cil_files(r)]:
            try:
                counts.append(inspect_file(path))
            except DatasetError as exc:
                if not skip_bad_files:
                    raise
                self.skipped.append(BadFile(path, exc.message))
                continue
            files.append(path)
        if not files:
            raise DatasetError(
                f"every file was unreadable ({len(self.skipped)} skipped)", where=str(self.root)
            )
        self.files: list[Path] = files
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(
            np.int64
        )  # file f holds [off[f], off[f+1])
        self._handles: OrderedDict[int, object] = OrderedDict()
        self._pid = os.getpid()
        self._targets: TargetsTable | None = None

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """(file number, row) of global frame ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame index {index} out of range for {len(self)} frames")
        f = int(np.searchsorted(self.offsets, index, side="right")) - 1
        return f, int(index - self.offsets[f])

    def where(self, index: int) -> str:
        f, row = self.locate(index)
        return f"{self.files[f]}[{row}]"

    def _handle(self, f: int):
        import h5py

        if self._pid != os.getpid():  # forked into a worker: never reuse the parent's handles
            self._handles = OrderedDict()
            self._pid = os.getpid()
        h = self._handles.get(f)
        if h is None:
            try:
                h = h5py.File(self.files[f], "r")
            except OSError as exc:
                raise DatasetError(f"cannot open: {exc}", where=str(self.files[f])) from None
            self._handles[f] = h
            if len(self._handles) > self.max_open_files:
                _, oldest = self._handles.popitem(last=False)
                oldest.close()
        else:
            self._handles.move_to_end(f)
        return h

    def read(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Raw frame (88, 200, 3) uint8 and targets row (28,) float32 of global frame ``index``."""
        f, row = self.locate(index)
        h = self._handle(f)
        try:
            rgb = h[cil.RGB_KEY][row]
            targets = h[cil.TARGETS_KEY][row]
        except OSError as exc:
            raise DatasetError(f"row {row} unreadable: {exc}", where=str(self.files[f])) from None
        return rgb, np.asarray(targets, dtype=np.float32)

    def targets(self) -> TargetsTable:
        """Every file's targets, decoded (read once, then cached; frames are not touched)."""
        if self._targets is None:
            self._targets = _read_targets(self.files)
        return self._targets

    def close(self) -> None:
        for h in self._handles.values():
            h.close()
        self._handles.clear()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_handles"] = OrderedDict()  # handles are per process; a worker opens its own
        return state


def _read_targets(files: list[Path]) -> TargetsTable:
    import h5py

    parts = []
    for path in files:
        try:
            with h5py.File(path, "r") as f:
                t = np.asarray(f[cil.TARGETS_KEY][...], dtype=np.float32)
        except (OSError, KeyError) as exc:
            raise DatasetError(f"cannot read targets: {exc}", where=str(path)) from None
        parts.append((t, decode_targets(t, str(path))))
    raw = np.concatenate([t for t, _ in parts])
    return TargetsTable(
        speed=np.concatenate([d[0] for _, d in parts]),
        command=np.concatenate([d[1] for _, d in parts]),
        action=np.concatenate([d[2] for _, d in parts]),
        noise=raw[:, cil.NOISE_FLAG] > 0.5,
        n_clamped_speed=sum(d[3] for _, d in parts),
        n_reach_goal=int((raw[:, cil.COMMAND] == 0).sum()),
    )


def read_steer_by_command(
    source: str | Path | CILIndex, *, skip_bad_files: bool = False
) -> dict[Command, np.ndarray]:
    """Expert steering values per command, from the targets only (fast: no frame is read).

    ``source`` is a folder, one file or an existing ``CILIndex``. Every command is a key, with an
    empty array when the data holds none of it.
    """
    index = source if isinstance(source, CILIndex) else CILIndex(source, skip_bad_files=skip_bad_files)
    table = index.targets()
    return {c: table.action[table.command == int(c), 0].astype(np.float64) for c in COMMANDS}
