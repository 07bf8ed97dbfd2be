"""sncm.machine: the CPU description every figure records, and the cap that runs a smaller class's paths."""

from __future__ import annotations

import pytest

from sncm import machine, runtime


def test_describe_names_the_cpu_its_class_and_the_flags_that_matter(monkeypatch):
    monkeypatch.delenv(machine.CAP_ENV, raising=False)  # the CPU as it is (the suite may run capped)
    d = machine.describe()
    assert d["cpu"] and d["cores"] >= 1
    assert set(d["flags"]) == {"avx2", "avx512f", "vnni", "bf16", "amx"}
    assert d["cpu_class"] in machine.CLASSES
    # the class is the largest whose flags the CPU has
    assert all(d["flags"][f] for f in machine.CLASSES[d["cpu_class"]])
    assert d["cpu_class"] in machine.one_line()
    flags = open("/proc/cpuinfo").read()
    assert d["flags"]["avx512f"] == (" avx512f" in flags)
    assert d["flags"]["bf16"] == (" avx512_bf16" in flags or " amx_bf16" in flags)


def test_a_cap_takes_flags_away_and_every_auto_choice_follows(monkeypatch):
    monkeypatch.delenv(machine.CAP_ENV, raising=False)
    native = machine.describe()
    monkeypatch.setenv(machine.CAP_ENV, "avx2")
    capped = machine.describe()
    assert capped["flags"]["bf16"] is False and capped["flags"]["avx512f"] is False
    assert capped["flags"]["avx2"] == native["flags"]["avx2"]
    assert capped["capped_from"] == native["cpu_class"] and "capped from" in machine.one_line()
    assert capped["isa_caps"][machine.CAP_ENV] == "avx2"
    # bf16 training and OpenVINO-by-default read the capped flags
    assert runtime.cpu_has_bf16() is False and runtime.resolve_backend("auto") == "onnxruntime"
    monkeypatch.setenv(machine.CAP_ENV, "sse")
    with pytest.raises(ValueError, match="SNCM_CPU_FLAGS_CAP must be one of"):
        machine.describe()
    with pytest.raises(ValueError, match="unknown flag"):
        machine.has("avx1024")
