"""What machine a figure came from: CPU model, the instruction-set flags that change this project's
numbers, core count. Every benchmark script, results JSON and demo summary records ``describe()``.

The flags that matter here:

- ``avx2``, ``avx512f``: the vector width of fp32 kernels (onnxruntime's MLAS, oneDNN, OpenVINO);
- ``vnni`` (AVX512-VNNI or AVX-VNNI): int8 dot products in one instruction. Without it, u8 x s8
  kernels multiply-add pairs into 16-bit sums (``vpmaddubsw``), which saturate when both 8-bit
  operands are large: the reason the exporter quantizes weights to 7 bits (export/README.md, "int8");
- ``bf16`` (AVX512-BF16 or AMX-BF16): native bf16 arithmetic, the condition for bf16 training
  autocast and OpenVINO bf16 inference (``--precision auto``, ``SNCM_BACKEND=auto``);
- ``amx``: AMX tiles (bf16 / int8 matrix units, Sapphire Rapids and later).

``cpu_class`` names the class a figure holds for: ``amx``, ``avx512-bf16``, ``avx512-vnni``,
``avx512``, ``avx2`` or ``other``. ``SNCM_CPU_FLAGS_CAP`` (a class name) makes ``describe()`` and
every ``auto`` choice that reads ``has()`` behave as on that class (used with oneDNN's and
OpenVINO's own ISA caps to run the AVX2 paths on a bigger CPU; see tests/README "CPU classes").
"""

from __future__ import annotations

import functools
import os
import platform
from pathlib import Path

# class -> the flags it has (each class includes the ones below it)
CLASSES: dict[str, tuple[str, ...]] = {
    "other": (),
    "avx2": ("avx2",),
    "avx512": ("avx2", "avx512f"),
    "avx512-vnni": ("avx2", "avx512f", "vnni"),
    "avx512-bf16": ("avx2", "avx512f", "vnni", "bf16"),
    "amx": ("avx2", "avx512f", "vnni", "bf16", "amx"),
}
CAP_ENV = "SNCM_CPU_FLAGS_CAP"
_ALIASES = {  # /proc/cpuinfo names -> ours
    "avx2": ("avx2",),
    "avx512f": ("avx512f",),
    "vnni": ("avx512_vnni", "avx_vnni"),
    "bf16": ("avx512_bf16", "amx_bf16"),
    "amx": ("amx_tile",),
}


@functools.cache
def _cpuinfo() -> tuple[str, frozenset[str]]:
    """(CPU model, /proc/cpuinfo flags) of the first processor listed."""
    model, flags = "", frozenset()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and not model:
            model = value.strip()
        elif key.strip() == "flags" and not flags:
            flags = frozenset(value.split())
    return model or platform.processor() or platform.machine(), flags


def _native_flags() -> dict[str, bool]:
    raw = _cpuinfo()[1]
    return {ours: any(n in raw for n in names) for ours, names in _ALIASES.items()}


def _classify(flags: dict[str, bool]) -> str:
    best = "other"
    for name, needs in CLASSES.items():
        if all(flags.get(f, False) for f in needs):
            best = name
    return best


def cap() -> str | None:
    """The class ``SNCM_CPU_FLAGS_CAP`` caps this machine at, or ``None``."""
    value = os.environ.get(CAP_ENV, "").strip().lower()
    if not value:
        return None
    if value not in CLASSES:
        raise ValueError(f"{CAP_ENV} must be one of {', '.join(CLASSES)}, got {value!r}")
    return value


def flags() -> dict[str, bool]:
    """The flags that matter (``avx2 avx512f vnni bf16 amx``), after any ``SNCM_CPU_FLAGS_CAP``."""
    native = _native_flags()
    capped = cap()
    if capped is None:
        return native
    allowed = set(CLASSES[capped])
    return {k: v and k in allowed for k, v in native.items()}


def has(flag: str) -> bool:
    """``has("bf16")``: the flag is on this CPU (and not capped away)."""
    if flag not in _ALIASES:
        raise ValueError(f"unknown flag {flag!r}; one of {', '.join(_ALIASES)}")
    return flags()[flag]


def cpu_class() -> str:
    return _classify(flags())


def describe() -> dict:
    """The machine a figure comes from, as every record of this project stores it."""
    model, _ = _cpuinfo()
    native = _native_flags()
    out = {
        "cpu": model,
        "cpu_class": cpu_class(),
        "flags": flags(),
        "cores": os.cpu_count(),
        "machine": platform.machine(),
        "os": f"{platform.system()} {platform.release()}",
    }
    if cap() is not None:
        out["capped_from"] = _classify(native)
        out["isa_caps"] = {
            k: os.environ[k] for k in (CAP_ENV, "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA") if k in os.environ
        }
    return out


def one_line() -> str:
    """``Intel(R) Xeon(R) ... (avx512: 2 cores)``: for a report's header or a benchmark's first line."""
    d = describe()
    capped = f", capped from {d['capped_from']}" if "capped_from" in d else ""
    return f"{d['cpu']} ({d['cpu_class']}{capped}; {d['cores']} cores)"
