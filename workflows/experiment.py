"""Experiments declared as data: ``sncm experiment run FILE [--quick] [--ray [ADDRESS]]``.

An experiment file (TOML, under ``experiments/``) names its settings and its stages; each stage runs
one of the project's commands (``sncm-sim``, ``sncm-train``, ``sncm-export``, ``sncm-bench``, ``sncm``)
with arguments filled from the settings and from the output folders of the stages it needs:

    name = "dagger_recipe"
    [settings]                      # {episodes} in a stage's run
    episodes = 100
    [quick]                         # --quick: settings replaced for a smoke run of every stage
    episodes = 1
    [[stage]]
    name = "expert"
    run = "sncm-sim collect --episodes {episodes} --seed 0 --out {out}"
    [[stage]]
    name = "train"
    needs = ["expert"]
    run = "sncm-train --data {expert} --out {out} --steps {steps}"
    cpus = 2

**Matrices** (``[matrix.<name>]``, the product of its axes) repeat a stage once per cell: a stage
with ``foreach = "jobs"`` (or a list of matrix names) becomes ``train@cil-seed0``, ... An axis value
that is a table binds its keys (``arm = [{arm = "cil", matching_weight = 0.0}, ...]``), a plain value
binds the axis's name (``seed = [0, 1, 2]``); the cell's values override the settings in that
stage's ``run``. A repeated stage that needs another repeated stage gets the same cell's; a stage
without ``foreach`` that needs a repeated stage waits for every cell and ``{<stage>}`` fills with
all their folders, space-separated. A need ``"train@{run}"`` is one cell of another stage, named by
this cell's values (``{train}`` in ``run``). ``[quick.matrix.<name>]`` replaces a matrix in a QUICK run.

A stage's ``env`` (a table) sets environment variables for its command; they are part of its key.

In ``run``: ``{out}`` is the stage's own output folder, ``{<stage>}`` a needed stage's folder,
``{last:<stage>:<glob>}`` the last file (name order) matching ``glob`` in it, ``{<setting>}`` a setting,
``{if_out:<glob>:<text>}`` the text when the stage's own folder already holds a match (``--resume`` for a
training stage that was killed midway).

**Outputs are keyed by their inputs.** A stage's key is the sha256 of its command template, the
settings it uses and the keys and output digests of the stages it needs; its folder is
``<root>/<stage>-<key[:12]>``. A stage whose folder holds its ``done.json`` is skipped, so a rerun does
only what is not done and a changed setting redoes only what depends on it. A stage killed midway runs
again in the same folder, where the project's commands resume (training from its checkpoints,
evaluations from their records). ``done.json`` keeps the command, the key, the digest of the outputs
(sha256 over every file's path, size and sha256), the commit, the machine and the time taken.

**A study's settings are fixed by its file**: with ``frozen = true`` the first finished stage that is an
evaluation (``result = true``) writes ``settings.lock.json``; a later run whose settings differ is refused.

**On Ray** (``--ray``: a local Ray; ``--ray ADDRESS``: a cluster), stages whose inputs are ready run as
Ray tasks at once, each with its ``cpus``; the code they run is fixed by the commit's wheel, built once
per run and handed to Ray's runtime environment (``py_modules``), not by the installed tree. Without
``--ray`` the stages run one after another in this process's environment.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from sncm import machine, provenance

COMMANDS = {
    "sncm-sim": "sncm.simulator.cli",
    "sncm-train": "sncm.training.cli",
    "sncm-export": "sncm.export.cli",
    "sncm-bench": "sncm.evaluation.bench",
    "sncm": "sncm.workflows.cli",
}
DONE, LOG, LOCK = "done.json", "stage.log", "settings.lock.json"
_FIELD = re.compile(r"\{([^{}]+)\}")


class ExperimentError(ValueError):
    """An experiment file that cannot run: unknown stage, cycle, missing setting, changed settings."""


@dataclass(frozen=True)
class Stage:
    name: str
    run: str
    needs: tuple[str, ...] = ()
    cpus: float = 1.0
    result: bool = False  # an evaluation: its first finish fixes a frozen experiment's settings
    foreach: tuple[str, ...] = ()  # matrices this stage repeats over (expanded by ``load``)
    values: tuple[tuple[str, object], ...] = ()  # an expanded stage's matrix cell
    refs: tuple[
        tuple[str, tuple[str, ...]], ...
    ] = ()  # a needed stage's name -> the expanded stages it means
    env: tuple[tuple[str, str], ...] = ()  # environment variables of its command (part of its key)

    def folders_of(self, need: str) -> tuple[str, ...]:
        return dict(self.refs).get(need, (need,))

    def settings(self, settings: dict) -> dict:
        """The experiment's settings with this stage's matrix cell over them."""
        return {**settings, **dict(self.values)}


@dataclass
class Experiment:
    name: str
    settings: dict
    stages: list[Stage]
    frozen: bool = False
    description: str = ""
    path: Path | None = None
    keys: dict[str, str] = field(default_factory=dict)
    matrices: dict = field(
        default_factory=dict
    )  # as resolved (QUICK's replacements in): part of a frozen lock


def _override(settings: dict, changes: dict[str, str]) -> dict:
    """``--set key=value`` changes, each parsed as the setting's own type."""
    out = dict(settings)
    for k, v in changes.items():
        if k not in settings:
            raise ExperimentError(f"--set {k}: no such setting; settings: {sorted(settings)}")
        kind = type(settings[k])
        try:
            out[k] = v if kind is str else (v.lower() in ("1", "true", "yes")) if kind is bool else kind(v)
        except ValueError:
            raise ExperimentError(f"--set {k}={v}: not a {kind.__name__}") from None
    return out


def load(path: Path, quick: bool = False, changes: dict[str, str] | None = None) -> Experiment:
    """An experiment file, checked: known stages, no cycle, every field of every ``run`` defined."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ExperimentError(f"cannot read the experiment {path}: {exc}") from None
    quick_part = dict(data.get("quick", {})) if quick else {}
    matrices = {**data.get("matrix", {}), **quick_part.pop("matrix", {})}  # [quick.matrix.x] replaces x
    settings = _override({**data.get("settings", {}), **quick_part}, changes or {})
    try:
        stages = [
            Stage(
                **{
                    **s,
                    "needs": tuple(s.get("needs", ())),
                    "foreach": (s["foreach"],)
                    if isinstance(s.get("foreach"), str)
                    else tuple(s.get("foreach", ())),
                    "env": tuple(sorted((str(k), str(v)) for k, v in s.get("env", {}).items())),
                }
            )
            for s in data.get("stage", [])
        ]
    except TypeError as exc:
        raise ExperimentError(f"{path}: a stage has an unknown or missing field ({exc})") from None
    stages = expand(stages, _matrices(matrices, path))
    exp = Experiment(
        data.get("name", Path(path).stem),
        settings,
        stages,
        bool(data.get("frozen", False)),
        data.get("description", ""),
        Path(path),
        matrices=matrices,
    )
    _check(exp)
    return exp


def _matrices(raw: dict, path) -> dict[str, list[tuple[str, dict]]]:
    """Each ``[matrix.<name>]`` as its cells: (label, values), the product of its axes in order."""
    import itertools

    out = {}
    for name, axes in raw.items():
        if (
            not isinstance(axes, dict)
            or not axes
            or not all(isinstance(v, list) and v for v in axes.values())
        ):
            raise ExperimentError(f"{path}: matrix {name!r} must map each axis to a non-empty list")
        options = []
        for axis, items in axes.items():
            opts = []
            for item in items:
                if isinstance(item, dict):
                    if not item:
                        raise ExperimentError(f"{path}: matrix {name!r}, axis {axis!r}: an empty table")
                    opts.append((str(next(iter(item.values()))), dict(item)))
                else:
                    opts.append((f"{axis}{item}", {axis: item}))
            options.append(opts)
        out[name] = [
            ("-".join(label for label, _ in cell), {k: v for _, vals in cell for k, v in vals.items()})
            for cell in itertools.product(*options)
        ]
    return out


def expand(stages: list[Stage], matrices: dict[str, list[tuple[str, dict]]]) -> list[Stage]:
    """Stages with ``foreach`` repeated per matrix cell, and every ``needs`` resolved to the expanded
    stages it means (the same cell's, or every cell's for a stage without ``foreach``)."""
    cells_of: dict[str, list[tuple[str, dict]]] = {}
    for st in stages:
        unknown = [m for m in st.foreach if m not in matrices]
        if unknown:
            raise ExperimentError(
                f"stage {st.name}: foreach {unknown}: no such matrix; matrices: {sorted(matrices)}"
            )
        cells = [c for m in st.foreach for c in matrices[m]]
        labels = [label for label, _ in cells]
        if len(set(labels)) != len(labels):
            raise ExperimentError(f"stage {st.name}: its matrices' cells repeat a label: {labels}")
        cells_of[st.name] = cells
    out = []
    for st in stages:
        for label, values in cells_of[st.name] or [(None, {})]:
            refs = []
            for need in st.needs:
                if "@" in need:  # one named cell ("train@{run}": the cell this cell's values name)
                    try:
                        one = need.format(**values)
                    except KeyError as exc:
                        raise ExperimentError(
                            f"stage {st.name}: needs {need!r}: no value {exc} in its cell"
                        ) from None
                    refs.append((need.split("@")[0], (one,)))
                    continue
                theirs = cells_of.get(need)
                if not theirs:
                    refs.append((need, (need,)))
                elif label is None:
                    refs.append((need, tuple(f"{need}@{lb}" for lb, _ in theirs)))
                elif label in {lb for lb, _ in theirs}:
                    refs.append((need, (f"{need}@{label}",)))
                else:
                    raise ExperimentError(
                        f"stage {st.name}@{label} needs {need!r}, which has no cell {label!r}"
                    )
            out.append(
                Stage(
                    name=st.name if label is None else f"{st.name}@{label}",
                    run=st.run,
                    needs=tuple(n for _, names in refs for n in names),
                    cpus=st.cpus,
                    result=st.result,
                    foreach=st.foreach,
                    values=tuple(sorted(values.items())),
                    refs=tuple(refs),
                    env=st.env,
                )
            )
    return out


def _check(exp: Experiment) -> None:
    names = [s.name for s in exp.stages]
    if len(set(names)) != len(names):
        raise ExperimentError(f"{exp.name}: stage names repeat: {names}")
    for s in exp.stages:
        if s.run.split()[0] not in COMMANDS:
            raise ExperimentError(f"stage {s.name}: runs {s.run.split()[0]!r}; one of {sorted(COMMANDS)}")
        for need in s.needs:
            if need not in names or names.index(need) >= names.index(s.name):
                raise ExperimentError(f"stage {s.name} needs {need!r}, which is not a stage listed before it")
        needed = dict(s.refs)
        for f in _FIELD.findall(s.run):
            head = f.split(":")[1] if f.startswith("last:") else "out" if f.startswith("if_out:") else f
            if head != "out" and head not in needed and head not in s.settings(exp.settings):
                raise ExperimentError(f"stage {s.name}: {{{f}}} is neither out, a needed stage nor a setting")
            if f.startswith("last:") and len(needed.get(head, ())) > 1:
                raise ExperimentError(f"stage {s.name}: {{{f}}} names one file of a stage with many cells")


def _used_settings(stage: Stage, settings: dict) -> dict:
    settings = stage.settings(settings)
    return {k: settings[k] for k in sorted(settings) if "{" + k + "}" in stage.run}


def output_digest(folder: Path) -> str:
    """sha256 over every file under ``folder`` (path, size, sha256), the stage's own records left out."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and str(p.relative_to(folder)) not in (DONE, LOG):  # the stage's own records only
            h.update(f"{p.relative_to(folder)}\0{p.stat().st_size}\0".encode())
            with p.open("rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
    return h.hexdigest()


def stage_key(stage: Stage, settings: dict, upstream: dict[str, dict]) -> str:
    """The stage's key: its command template, the settings it uses, the needed stages' keys and digests."""
    doc = {
        "run": stage.run,
        **({"env": dict(stage.env)} if stage.env else {}),
        "settings": _used_settings(stage, settings),
        "needs": {n: [upstream[n]["key"], upstream[n]["digest"]] for n in stage.needs},
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def command(stage: Stage, settings: dict, out: Path, folders: dict[str, Path]) -> list[str]:
    """The stage's argv with every field filled."""

    settings = stage.settings(settings)
    needed = dict(stage.refs)

    def fill(m: re.Match) -> str:
        f = m.group(1)
        if f == "out":
            return str(out)
        if f.startswith("if_out:"):  # text when the stage's own folder already holds a match (a resume)
            _, pattern, text = f.split(":", 2)
            return text if any(out.glob(pattern)) else ""
        if f.startswith("last:"):
            _, name, pattern = f.split(":", 2)
            folder = folders[stage.folders_of(name)[0]]
            found = sorted(folder.glob(pattern))
            if not found:
                raise ExperimentError(f"stage {stage.name}: nothing matches {pattern} in {folder}")
            return str(found[-1])
        if f in needed:
            return " ".join(shlex.quote(str(folders[n])) for n in needed[f])
        return str(settings[f])

    return shlex.split(_FIELD.sub(fill, stage.run))


def _argv(cmd: list[str]) -> list[str]:
    """``sncm-train --x`` as ``python -c 'from sncm.training.cli import main; ...' --x``."""
    module = COMMANDS[cmd[0]]
    code = f"import sys; from {module} import main; sys.exit(main(sys.argv[1:]))"
    return [sys.executable, "-c", code, *cmd[1:]]


def run_stage(cmd: list[str], out: Path, env: dict | None = None) -> dict:
    """Run one stage's command into ``out`` (its log beside it); the finished stage's record."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    with (out / LOG).open("a") as log:
        log.write(f"=== {time.strftime('%Y-%m-%dT%H:%M:%S')} {shlex.join(cmd)}\n")
        log.flush()
        rc = subprocess.run(
            _argv(cmd), stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})}
        ).returncode
    if rc != 0:
        raise ExperimentError(f"{shlex.join(cmd)} exited {rc}; its log: {out / LOG}")
    return {
        "command": cmd,
        "wall_s": round(time.time() - t0, 1),
        "digest": output_digest(out),
        "machine": machine.one_line(),
    }


def _fixed(exp: Experiment) -> dict:
    """What a frozen experiment fixes: its settings, and its matrices when it has any (the arms'
    weights, the seeds); a file without matrices hashes as before they existed."""
    return {"settings": exp.settings, "matrix": exp.matrices} if exp.matrices else exp.settings


def _settings_hash(exp: Experiment) -> str:
    return hashlib.sha256(json.dumps(_fixed(exp), sort_keys=True).encode()).hexdigest()


def _check_frozen(exp: Experiment, root: Path) -> None:
    lock = root / LOCK
    if exp.frozen and lock.exists():
        held = json.loads(lock.read_text())
        if held["settings_sha256"] != _settings_hash(exp):
            raise ExperimentError(
                f"{exp.name}: its settings changed after its first result ({lock}: {held['settings']}, now "
                f"{_fixed(exp)}); a study's settings are fixed before its first figure: start a new experiment"
            )


def _record(exp: Experiment, root: Path, stage: Stage, out: Path, key: str, rec: dict) -> dict:
    prov = provenance.describe(base=root, command=rec["command"])
    done = {"stage": stage.name, "key": key, **rec, "commit": prov["commit"], "dirty": prov.get("dirty")}
    (out / DONE).write_text(json.dumps(done, indent=1))
    if exp.frozen and stage.result and not (root / LOCK).exists():
        lock = {"settings": _fixed(exp), "settings_sha256": _settings_hash(exp), "first_result": stage.name}
        (root / LOCK).write_text(json.dumps(lock, indent=1))
    return done


class Runner:
    """Resolves each stage's key and folder, and runs what is not done (locally or on Ray)."""

    def __init__(self, exp: Experiment, root: Path, progress=print) -> None:
        self.exp, self.root, self.say = exp, root, progress
        self.done: dict[str, dict] = {}
        self.folders: dict[str, Path] = {}

    def _folder(self, stage: Stage) -> tuple[str, Path] | None:
        """(key, folder) once every needed stage is done; None before."""
        if any(n not in self.done for n in stage.needs):
            return None
        key = stage_key(stage, self.exp.settings, self.done)
        return key, self.root / f"{stage.name}-{key[:12]}"

    def _finished(self, stage: Stage, key: str, out: Path) -> bool:
        if (out / DONE).exists():
            self.done[stage.name] = json.loads((out / DONE).read_text())
            self.folders[stage.name] = out
            return True
        return False

    def run_local(self) -> dict[str, dict]:
        for stage in self.exp.stages:
            key, out = self._folder(stage)
            if self._finished(stage, key, out):
                self.say(f"[{stage.name}] done before ({out.name})")
                continue
            self.say(f"[{stage.name}] running in {out}")
            rec = run_stage(command(stage, self.exp.settings, out, self.folders), out, env=dict(stage.env))
            self.done[stage.name] = _record(self.exp, self.root, stage, out, key, rec)
            self.folders[stage.name] = out
        return self.done

    def run_ray(self, address: str | None, wheel: Path) -> dict[str, dict]:
        import ray

        if ray.is_initialized():  # Ray takes a local wheel only at the job level (ray.init)
            raise ExperimentError(
                "this process is already connected to Ray: an experiment is its own Ray job, whose code "
                "is the run's wheel; run `sncm experiment run FILE --ray ADDRESS` from its own process"
            )
        commit, dirty = provenance.source_commit()
        ray.init(
            address=address,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={
                "py_modules": [str(wheel)],
                "env_vars": {
                    provenance.WHEEL_COMMIT_ENV: f"{commit or 'unknown'}{'+dirty' if dirty else ''}"
                },
            },
        )
        task = ray.remote(_ray_stage)
        pending: dict = {}
        left = list(self.exp.stages)
        while left or pending:
            for stage in list(left):
                found = self._folder(stage)
                if found is None:
                    continue
                left.remove(stage)
                key, out = found
                if self._finished(stage, key, out):
                    self.say(f"[{stage.name}] done before ({out.name})")
                    continue
                self.say(f"[{stage.name}] submitted ({stage.cpus:g} CPU) -> {out}")
                cmd = command(stage, self.exp.settings, out, self.folders)
                pending[task.options(num_cpus=stage.cpus).remote(cmd, str(out), dict(stage.env))] = (
                    stage,
                    key,
                    out,
                )
            if not pending:
                if left:
                    raise ExperimentError(
                        f"stages {[s.name for s in left]} wait on stages that did not finish"
                    )
                break
            ready, _ = ray.wait(list(pending), num_returns=1)
            stage, key, out = pending.pop(ready[0])
            try:
                rec = ray.get(ready[0])
            except ray.exceptions.RayError as exc:
                raise ExperimentError(f"stage {stage.name} failed on Ray: {str(exc)[:500]}") from None
            self.done[stage.name] = _record(self.exp, self.root, stage, out, key, rec)
            self.folders[stage.name] = out
            self.say(f"[{stage.name}] finished in {rec['wall_s']} s")
        ray.shutdown()
        return self.done


def wheel_dir() -> str:
    """Where Ray unpacked the run's wheel for this task: the ``PYTHONPATH`` entry of the job's
    ``py_modules`` that holds an ``sncm`` package (not ``sncm.__file__``: in a worker started from a
    checkout, the driver's working directory comes first on ``sys.path`` and its sncm/ shadows it)."""
    for entry in os.environ.get("PYTHONPATH", "").split(os.pathsep):
        if entry and (Path(entry) / "sncm" / "__init__.py").exists():
            return str(Path(entry).resolve())
    raise ExperimentError("no py_modules entry holding sncm on this Ray worker's PYTHONPATH")


def _ray_stage(cmd: list[str], out: str, env: dict | None = None) -> dict:
    """A stage as a Ray task: the command runs with the code of the run's wheel (this task's
    ``py_modules``), whatever is installed where the task lands."""
    code_root = wheel_dir()
    # PYTHONSAFEPATH: the command's `python -c` does not put its working directory first on sys.path
    # (a checkout's own sncm/ would shadow the wheel), so it imports the wheel's sncm; the wheel has no
    # git, so the commit it was built from travels with the task (sncm.provenance reads it)
    rec = run_stage(cmd, Path(out), env={**(env or {}), "PYTHONPATH": code_root, "PYTHONSAFEPATH": "1"})
    return {**rec, "code": code_root}  # where the stage's sncm came from: the run's wheel, unpacked by Ray


def build_wheel(dest: Path) -> Path:
    """The project's wheel at this tree (no dependencies): the code a Ray run is fixed to."""
    project = Path(__file__).resolve().parents[1]
    dest.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(dest),
            str(project),
        ],
        check=True,
        capture_output=True,
    )
    return sorted(dest.glob("sncm-*.whl"), key=lambda p: p.stat().st_mtime)[-1]


def upto(stages: list[Stage], names: list[str]) -> list[Stage]:
    """The stages named and every stage they need, transitively, in the file's order: ``--until``
    (a partial run: its folders and keys are the whole run's, so a later full run skips them; a
    matrix stage's name stands for all its cells)."""
    by_name = {s.name: s for s in stages}
    # a matrix stage's name stands for all its cells ("train" = train@a, train@b, ...)
    todo = [s.name for n in names for s in stages if s.name == n or s.name.startswith(n + "@")]
    unknown = [n for n in names if n not in by_name and not any(m.startswith(n + "@") for m in by_name)]
    if unknown:
        raise ExperimentError(
            f"--until names no stage of this experiment: {unknown} (stages: {list(by_name)})"
        )
    keep: set[str] = set()
    while todo:
        name = todo.pop()
        if name not in keep:
            keep.add(name)
            todo.extend(by_name[name].needs)
    return [s for s in stages if s.name in keep]


def run(
    path: Path,
    root: Path | None = None,
    *,
    quick: bool = False,
    ray: str | None = None,
    changes=None,
    until: list[str] | None = None,
    progress=print,
) -> dict:
    """Run an experiment file (``ray``: None = locally, "" = a local Ray, else a cluster's address;
    ``until``: only those stages and what they need)."""
    exp = load(path, quick, changes)
    if until:
        exp.stages = upto(exp.stages, until)
    # absolute: stage folders reach Ray tasks on other machines as paths (the run folder on storage
    # every node sees); a relative one would land in each worker's own working directory
    root = (root or Path("runs") / "experiments" / (exp.name + ("-quick" if quick else ""))).resolve()
    root.mkdir(parents=True, exist_ok=True)
    _check_frozen(exp, root)
    (root / "experiment.json").write_text(
        json.dumps({"file": str(path), "quick": quick, "settings": exp.settings}, indent=1)
    )
    runner = Runner(exp, root, progress)
    if ray is None:
        return runner.run_local()
    return runner.run_ray(ray or None, build_wheel(root / "wheel"))


def main(argv: list[str]) -> int:
    from sncm.cli import ArgumentParser

    p = ArgumentParser(
        prog="sncm experiment run",
        description="Run an experiment file's stages that are not done (outputs keyed by their inputs).",
    )
    p.add_argument("file", type=Path, help="an experiment file (experiments/*.toml)")
    p.add_argument("--out", type=Path, default=None, help="its run folder (default runs/experiments/<name>)")
    p.add_argument(
        "--quick", action="store_true", help="the file's [quick] settings: a smoke run of every stage"
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="stages as Ray tasks (no ADDRESS: a local Ray)",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="change a setting (repeatable)"
    )
    p.add_argument(
        "--until",
        action="append",
        default=[],
        metavar="STAGE",
        help="run only this stage and the stages it needs (repeatable); the rest waits for a later run",
    )
    args = p.parse_args(argv)
    try:
        changes = dict(kv.split("=", 1) for kv in args.set)
    except ValueError:
        p.error("--set takes KEY=VALUE")
    try:
        done = run(args.file, args.out, quick=args.quick, ray=args.ray, changes=changes, until=args.until)
    except (ExperimentError, subprocess.CalledProcessError) as exc:
        print(f"sncm experiment: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: v["key"][:12] for k, v in done.items()}, indent=1))
    return 0
