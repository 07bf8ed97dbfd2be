"""The deployment registry: load and verify a bundle, build its monitor, swap it in as one.

The served bundle and its monitor form one ``Deployment`` behind a single reference: a batch reads
it once and uses that bundle throughout, and a reload swaps the reference only after the new bundle
is fully verified, so requests in flight during a swap finish on the old one. Which folders a
reload may load is this module's business too (the path policy), so no transport decides it.
"""

from __future__ import annotations

import asyncio
import ctypes
import gc
import logging
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sncm.errors import InvalidInputError, SNCMError
from sncm.runtime import BundleRunner, RuntimeOptions
from sncm.service.errors import ForbiddenPathError, NotReadyError, ReloadFailedError
from sncm.service.monitor import SteeringMonitor
from sncm.service.settings import Settings

log = logging.getLogger("sncm.service")
_ABS_PATH = re.compile(r"(?<![\w.])/(?:[^\s:'\"]+/)+([^\s:'\"/]+)")


def public(message: str) -> str:
    """A message fit for a response body: absolute paths cut to their last part, memory addresses gone."""
    message = _ABS_PATH.sub(lambda m: m.group(1), message)
    return re.sub(r" at 0x[0-9a-fA-F]+", "", message)


def _release_memory() -> None:
    """After a reload: collect the old deployment's cycles, then hand freed heap back to the OS
    (glibc keeps what onnxruntime freed in its arenas, which showed as RSS growing with each reload)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim
        pass


@dataclass(frozen=True)
class Deployment:
    """A verified policy and the monitor built from its manifest; swapped as one."""

    policy: BundleRunner
    monitor: SteeringMonitor
    loaded_at: float


class Registry:
    """Holds the one ``Deployment`` being served; ``reload`` replaces it atomically.

    ``on_reload(outcome)`` is told "ok" or "failed" after every reload attempt (the metrics)."""

    def __init__(
        self,
        settings: Settings,
        policy: BundleRunner | None = None,
        on_reload: Callable[[str], None] | None = None,
    ) -> None:
        self.settings = settings
        self._on_reload = on_reload or (lambda outcome: None)
        self._current: Deployment | None = self._deploy(policy) if policy is not None else None
        self._lock = asyncio.Lock()
        self.load_error: str | None = None

    @property
    def loaded(self) -> bool:
        return self._current is not None

    @property
    def current(self) -> Deployment:
        """The deployment to serve with; ``NotReadyError`` while none is loaded."""
        dep = self._current
        if dep is None:
            why = f": {self.load_error}" if self.load_error else " yet"
            raise NotReadyError(f"no bundle is loaded{why}")
        return dep

    def peek(self) -> Deployment | None:
        """The deployment, or None (for readers that report state rather than serve)."""
        return self._current

    def why_not_loaded(self) -> str:
        return public(self.load_error) if self.load_error else "no bundle loaded yet"

    def _deploy(self, policy: BundleRunner) -> Deployment:
        st = self.settings
        monitor = SteeringMonitor.from_manifest(
            policy.manifest,
            history_points=st.history_points,
            history_interval_s=st.history_interval_s,
            intake=st.monitor_intake(),
        )
        return Deployment(policy, monitor, time.time())

    def _load(self, path: Path) -> Deployment:
        st = self.settings
        opts = RuntimeOptions(
            st.threads,
            st.inter_op_threads,
            st.int8_option(),
            backend=st.backend,
            openvino_precision=st.openvino_precision,
        )
        policy = BundleRunner.load(path, opts)
        log.info(
            "bundle %s: %s on %s (int8 setting %s, check %s)%s",
            policy.model_version,
            "int8" if policy.int8 else "fp32",
            policy.backend_label,
            st.int8,
            policy.int8_check,
            "".join(f"; {n}" for n in policy.notes),
        )
        return self._deploy(policy)

    def reload_path(self, bundle: str | None) -> Path:
        """The bundle a reload may load: the configured one, or a folder inside the bundle root.

        Refusals never say whether a path exists (no probing of the host's files through this route).
        """
        if not bundle:
            if self.settings.bundle is None:
                raise InvalidInputError("no bundle given and SNCM_BUNDLE is not set", where="bundle")
            return self.settings.bundle
        root = self.settings.reload_root()
        if root is None:
            raise ForbiddenPathError("reloading another bundle needs SNCM_BUNDLE_ROOT", where="bundle")
        candidate = Path(bundle)
        if not candidate.is_absolute():
            candidate = root / candidate
        resolved = candidate.resolve()
        if resolved != root and root not in resolved.parents:
            raise ForbiddenPathError("the bundle must be a folder inside the bundle root", where="bundle")
        return resolved

    async def reload(self, bundle: str | Path | None = None) -> dict:
        """Load and verify ``bundle`` (default: the configured one) beside the old, then swap atomically."""
        path = self.reload_path(str(bundle) if bundle else None)
        async with self._lock:
            old = self._current
            try:
                new = await asyncio.to_thread(self._load, path)
            except Exception as exc:  # any failure to load is the bundle's, and the old one keeps serving
                self._on_reload("failed")
                serving = f"still serving {old.policy.model_version}" if old else "nothing is being served"
                if not isinstance(exc, SNCMError):
                    log.exception("unexpected error loading %s", path)
                self.load_error = str(exc)
                reason = public(str(exc)) if isinstance(exc, SNCMError) else "unexpected error (logged)"
                raise ReloadFailedError(f"bundle {path.name!r} not loaded ({serving}): {reason}") from None
            self._current = new  # one reference store: atomic for every reader
            self.load_error = None
            self._on_reload("ok")
        log.info("serving %s from %s", new.policy.model_version, path)
        previous = old.policy.describe() if old else None
        del old
        await asyncio.to_thread(_release_memory)
        return {"status": "ok", "serving": new.policy.describe(), "previous": previous}
