"""A bundle's manifest in a readable form, after verifying every graph's hash (``sncm-export inspect``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sncm.manifest import Manifest, load_bundle_manifest, verify_bundle_files
from sncm.steering import BIN_CENTERS


def _shape(spec) -> str:
    return ", ".join(f"{t.name} {t.dtype}[{','.join(str(d) for d in t.shape)}]" for t in spec)


def _prior_line(name: str, p: list[float]) -> str:
    p = np.asarray(p)
    mean = float((p * BIN_CENTERS).sum())
    sd = float(np.sqrt((p * (BIN_CENTERS - mean) ** 2).sum()))
    return f"  {name:<12} mean {mean:+.3f}  sd {sd:.3f}"


def describe_manifest(m: Manifest) -> str:
    """Readable multi-line summary of a manifest."""
    lines = [
        f"model      {m.model_name} {m.model_version}   (format {m.format_version}, created {m.created_at})",
        f"exporter   {m.exporter}, opset {m.opset}, feature dim {m.feature_dim}",
        f"checkpoint sha256 {m.source_checkpoint_sha256}",
        f"frame      {m.frame.dtype} {m.frame.height}x{m.frame.width}x{m.frame.channels} {m.frame.layout} "
        f"{m.frame.color}; {m.frame.normalisation}",
        f"speed      {m.speed.unit} (max {m.speed.max})",
        "commands   " + ", ".join(f"{k}={v}" for k, v in m.commands.items()),
        "graphs",
    ]
    for key, g in m.graphs.items():
        lines.append(f"  {key:<12} {g.file:<26} {g.sha256[:16]}…  {_shape(g.inputs)} -> {_shape(g.outputs)}")
    p = m.parity
    lines.append(f"parity     tolerance {p.tolerance:g}; end to end {p.end_to_end_max_abs_diff:.3g}")
    for key in m.graphs:
        val = (
            f"  validation {p.validation[key].max_abs_diff:.3g} (n={p.validation[key].n_samples})"
            if p.validation
            else ""
        )
        lines.append(
            f"  {key:<12} random {p.random[key].max_abs_diff:.3g} (n={p.random[key].n_samples}){val}"
        )
    d = m.drift
    lines.append(
        f"drift      {d.method}, window N={d.window}, min samples {d.min_samples}, "
        f"{d.trials} trials, quantile {d.quantile}"
    )
    for name, t in d.thresholds.items():
        lines.append(
            f"  {name:<12} D_B threshold {t.threshold:.4f}   false alarms <= {t.false_alarm_rate:.3%}"
        )
    lines += _monitor_lines(m)
    lines.append("priors")
    lines += [_prior_line(name, prior) for name, prior in m.priors.items()]
    if m.int8 is not None:
        lines.append(
            f"int8       steer max |int8 - fp32| {m.int8.steer_max_abs_diff:.4f}, action "
            f"{m.int8.action_max_abs_diff:.4f} on {m.int8.calibration_frames} calibration frames"
        )
        c = m.int8.check
        if c is None:
            lines.append(
                "  check      none (format 1): its int8 graphs cannot be checked where they are served"
            )
        else:
            cpu = c.exported_on.get("cpu_class", "?")
            lines.append(
                f"  check      {c.frames} frames in {c.file}: int8 arithmetic vs fp32 steer {c.steer_max_abs_diff:.4f}, "
                f"exporting CPU's kernels ({cpu}) {c.kernel_steer_max_abs_diff:.4f}; "
                f"{'7' if c.reduce_range else '8'}-bit weights"
            )
        for key, g in m.int8.graphs.items():
            lines.append(f"  {key:<12} {g.file:<31} {g.sha256[:16]}…")
    else:
        lines.append("int8       none")
    if m.training:
        lines.append(
            f"training   step {m.training.get('step')}, precision {m.training.get('precision')}, "
            f"metrics {m.training.get('metrics')}"
        )
    return "\n".join(lines)


def describe(bundle_dir: str | Path) -> str:
    """Validate the manifest, verify every hash (``BundleError`` names a bad file), and describe it."""
    m = load_bundle_manifest(bundle_dir)
    verify_bundle_files(bundle_dir, m)
    n = len(m.graphs) + (len(m.int8.graphs) if m.int8 else 0)
    return (
        f"bundle     {Path(bundle_dir)}\n{describe_manifest(m)}\nverified   {n} graphs: every sha256 matches"
    )


def _monitor_lines(m) -> list[str]:
    """The passage reference (manifest format 3 and later), or why the monitor is uncalibrated."""
    ref = m.monitor
    if ref is None:
        return [
            f"monitor    uncalibrated: no passage reference (format {m.format_version}); re-export with --reference"
        ]
    src = ref.source
    lines = [
        f"monitor    {ref.method} from {src.get('folder', '?')} ({src.get('episodes', '?')} episodes, "
        f"{src.get('frames', '?')} frames); window {ref.window} passages, verdict after {ref.min_passages}",
        f"  vehicle    wheelbase {ref.rules.wheelbase:g} m, steer limit {ref.rules.max_steer_deg:g} deg, frame "
        f"{ref.rules.frame_s:g} s (from the {'demonstrations' if ref.vehicle_source == 'demonstrations' else 'defaults: the demonstrations did not say'})",
    ]
    for name, c in ref.commands.items():
        if c.bounds is None:
            lines.append(f"  {name:<12} uncalibrated ({c.passages} demonstration passages)")
            continue
        b = ", ".join(f"{k} [{lo:.2f}, {hi:.2f}]" for k, (lo, hi) in c.bounds.items())
        stop = c.interrupted_alarm if c.interrupted_alarm is not None else "none"
        either = "" if c.combined_alarm is None else f", {c.combined_alarm} either"
        lines.append(
            f"  {name:<12} {c.passages} passages: {b}; alarm {c.alarm} unlike, {stop} interrupted{either}"
        )
    return lines
