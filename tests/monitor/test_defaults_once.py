"""Each monitor default is written once, in ``sncm.monitor``: a test fails when another place writes
one again (a literal default for a monitor setting in the service's settings, a function default for
one of the monitor's knobs outside the package, or two of the package's rule classes defining the
same field)."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

from sncm.monitor import IntakeRules, PassageRules, ReferenceConfig

ROOT = Path(__file__).resolve().parents[2]
RULE_CLASSES = (PassageRules, ReferenceConfig, IntakeRules)
# the knobs whose names mean the monitor's wherever they appear (generic ones such as max_frames or window
# are other things elsewhere); each must be a field of a rule class
KNOBS = {
    "gap_s", "agent_share", "skip_repeats", "frame_min_speed", "stall_frames", "frozen_share",
    "stuck_after_frames", "one_stop_once", "smooth_frames", "shift_yaw_share", "shift_bound", "hole_width",
    "yaw_margin", "window_false_alarm", "min_passages", "min_speed",
}  # fmt: skip
ALIASES = {"passage_gap_s", "dt_s"}  # names the service and the evaluation used for gap_s and frame_s
OUTSIDE = ("service", "evaluation", "export", "clients", "workflows", "benchmarks", "sncm", "training")


def _literal(node) -> bool:
    return (
        isinstance(node, ast.Constant)
        and isinstance(node.value, int | float | bool)
        and node.value is not None
    )


def _function_defaults(tree: ast.AST):
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            pos = fn.args.args[len(fn.args.args) - len(fn.args.defaults) :]
            kw = [
                (a, d) for a, d in zip(fn.args.kwonlyargs, fn.args.kw_defaults, strict=True) if d is not None
            ]
            for a, d in [*zip(pos, fn.args.defaults, strict=True), *kw]:
                yield fn.name, a.arg, d


def test_the_knobs_are_fields_of_the_rule_classes():
    fields = {f.name for c in RULE_CLASSES for f in dataclasses.fields(c)}
    assert fields >= KNOBS - {"min_speed"} and "min_speed" in fields


def test_the_rule_classes_define_each_field_once():
    seen: dict[str, str] = {}
    for cls in RULE_CLASSES:
        for f in dataclasses.fields(cls):
            assert f.name not in seen, f"{f.name} is defined by {seen[f.name]} and {cls.__name__}"
            seen[f.name] = cls.__name__


def test_no_monitor_default_is_written_outside_the_monitor_package():
    found = []
    for folder in OUTSIDE:
        for path in sorted((ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text())
            for name, arg, default in _function_defaults(tree):
                if arg in KNOBS | ALIASES and _literal(default):
                    found.append(f"{path.relative_to(ROOT)}: {name}({arg}={default.value})")
            for node in ast.walk(tree):  # module constants like GAP_S = 2.0
                if isinstance(node, ast.Assign) and _literal(node.value):
                    for t in node.targets:
                        if isinstance(t, ast.Name) and t.id.lower() in KNOBS | ALIASES:
                            found.append(f"{path.relative_to(ROOT)}: {t.id} = {node.value.value}")
    assert not found, "monitor defaults written outside sncm.monitor:\n" + "\n".join(found)


def test_the_service_settings_read_the_monitor_defaults():
    from sncm.service.settings import Settings

    tree = ast.parse((ROOT / "service" / "settings.py").read_text())
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and node.target.id.startswith("monitor_")
        ):
            call = node.value
            default = (
                next((k.value for k in call.keywords if k.arg == "default"), None)
                if isinstance(call, ast.Call)
                else call
            )
            assert not _literal(default), f"Settings.{node.target.id} writes its default as a literal"
    s, rules = Settings(), IntakeRules()
    assert (
        s.monitor_min_speed_ms,
        s.monitor_agent_share,
        s.monitor_skip_repeats,
        s.monitor_passage_gap_s,
    ) == (
        rules.frame_min_speed,
        rules.agent_share,
        rules.skip_repeats,
        rules.gap_s,
    )
    assert s.monitor_intake() == rules
