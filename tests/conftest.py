"""Shared test settings. Fixtures of one part live in that part's tests/<part>/conftest.py."""

import json
import os
import shutil
from pathlib import Path

import pytest

# Two cores on CI: keep torch and onnxruntime from oversubscribing them when tests run servers.
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_collection_modifyitems(session, config, items):
    """The longest modules (the quick demo, the study, the benchmarks/ shell scripts' smoke runs: 1.5 to
    3 minutes each on a quiet machine) first, so that under ``make test``'s two xdist workers
    (``--dist loadfile``) they run beside the rest instead of after it. A stable sort: the order
    within each group is the collection's."""

    def rank(item) -> int:
        if "workflows" in item.path.parts or item.path.name.endswith("_script.py"):
            return 0
        return 1 if item.get_closest_marker("slow") else 2

    items.sort(key=rank)


# --- Shared fixtures: a tiny dataset, checkpoint and bundle (owned by the export part) -----------------
#
# Session-scoped, built once per pytest run (about 20 s on 2 cores), for every part's tests:
#
# ``tiny_data_dir``   CIL folder, 2 files x 200 frames (``write_synthetic_dataset``, seed 0); balanced
#                     commands, frames whose road bends with the expert steer (left < 0 < right).
# ``tiny_val_dir``    CIL folder, 2 files x 200 frames, seed 1 (100 frames per command).
# ``tiny_checkpoint`` Path of a checkpoint (``save_checkpoint`` format): an SNCMPolicy with
#                     feature_dim 64, dropout 0, trained for TINY_TRAIN_STEPS plain-MSE Adam steps on
#                     ``tiny_data_dir`` (not the trainer), so its steer follows the frame (left branch
#                     on left frames < 0, right > 0). Priors from the data (``smoothed_prior`` per
#                     command); config {"loss": {"memory_capacity": 200}} so the bundle's drift window
#                     N is 200 and drift tests need few requests.
# ``tiny_bundle``     Path of a bundle exported from it with ``val_dir=tiny_val_dir`` (fp32 only, drift
#                     method "validation_outputs", window 200). Read-only: copy it before changing it.
#                     ``tiny_int8_bundle`` is the same with ``--int8`` (slower; only where needed).

TINY_TRAIN_STEPS = 100
TINY_MEMORY_CAPACITY = 200


def _built_once(tmp_path_factory, name: str, build):
    """``build(folder)`` once per pytest run, shared by every xdist worker: the first worker to ask
    builds under a file lock in the run's common temp folder, the others wait and reuse what it wrote
    (``make test``'s two workers used to build each fixture twice: ~1.5 minutes of CPU). Without xdist
    it is a plain ``mktemp``. ``build`` returns a path inside ``folder`` or a dict of such paths;
    what it wrote is read-only for the tests, as each fixture's docstring says."""
    from filelock import FileLock

    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return build(tmp_path_factory.mktemp(name))
    folder = tmp_path_factory.getbasetemp().parent / f"shared-{name}"
    done = folder.with_name(folder.name + ".json")
    with FileLock(str(folder) + ".lock"):
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            made = build(folder)
            rel = (
                {k: str(Path(v).relative_to(folder)) for k, v in made.items()}
                if isinstance(made, dict)
                else str(Path(made).relative_to(folder))
            )
            done.write_text(json.dumps(rel))
    rel = json.loads(done.read_text())
    return {k: folder / v for k, v in rel.items()} if isinstance(rel, dict) else folder / rel


def _tiny_dataset(path, seed):
    from sncm.training.synthetic import SyntheticSpec, write_synthetic_dataset

    write_synthetic_dataset(path, SyntheticSpec(n_files=2, frames_per_file=200, seed=seed))
    return path


def _read_cil_arrays(data_dir):
    import h5py
    import numpy as np

    from sncm import cil

    rgb, targets = [], []
    for p in sorted(data_dir.glob(cil.FILE_GLOB)):
        with h5py.File(p, "r") as f:
            rgb.append(f[cil.RGB_KEY][:])
            targets.append(f[cil.TARGETS_KEY][:])
    return np.concatenate(rgb), np.concatenate(targets)


def _train_tiny_policy(data_dir, steps=TINY_TRAIN_STEPS, seed=0):
    """A few seconds of real torch steps: plain MSE on each frame's commanded branch.

    Batch 32 and the learning rate decayed to 1e-4 (cosine): with a constant 2e-3 at batch 16 the
    100-step model was as good or as bad as the last noisy steps left it, and which one depended on
    the CPU's fp32 kernels (on an AMD EPYC with AVX-512-BF16 it steered 0.1-0.16 the wrong way on
    straight road, where the Xeons' model did not); decayed, it steers within ~0.04 of its frames'
    steer at 100, 200 and 300 steps alike."""
    import numpy as np
    import torch

    from sncm import cil
    from sncm.commands import from_cil_code
    from sncm.frame import cil_speed_to_ms
    from sncm.steering import smoothed_prior
    from sncm.training.model import ModelConfig, SNCMPolicy

    rgb, targets = _read_cil_arrays(data_dir)
    images = torch.from_numpy(rgb)
    speeds = torch.from_numpy(cil_speed_to_ms(targets[:, cil.SPEED_KMH])[0]).view(-1, 1)
    commands = torch.tensor([int(from_cil_code(c)) for c in targets[:, cil.COMMAND]])
    actions = torch.from_numpy(targets[:, list(cil.EXPERT_ACTION)].copy())
    torch.manual_seed(seed)
    model = SNCMPolicy(ModelConfig.no_dropout(feature_dim=64))
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=1e-4)
    gen = torch.Generator().manual_seed(seed)
    model.train()
    for _ in range(steps):
        idx = torch.randint(0, len(images), (32,), generator=gen)
        loss = ((model(images[idx], speeds[idx], commands[idx]) - actions[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    priors = np.stack([smoothed_prior(targets[commands.numpy() == i, cil.STEER]) for i in range(4)])
    return model.eval(), torch.from_numpy(priors), loss.item()


@pytest.fixture(scope="session")
def tiny_data_dir(tmp_path_factory):
    """CIL folder (2 x 200 synthetic frames, seed 0) the tiny checkpoint is trained on."""
    return _built_once(tmp_path_factory, "tiny_data", lambda d: _tiny_dataset(d, seed=0))


@pytest.fixture(scope="session")
def tiny_val_dir(tmp_path_factory):
    """CIL folder (2 x 200 synthetic frames, seed 1): validation frames for export and drift tests."""
    return _built_once(tmp_path_factory, "tiny_val", lambda d: _tiny_dataset(d, seed=1))


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory, tiny_data_dir):
    """Path of a briefly trained SNCMPolicy checkpoint (see the block comment above)."""
    return _built_once(tmp_path_factory, "tiny_ckpt", lambda d: _write_tiny_checkpoint(d, tiny_data_dir))


def _write_tiny_checkpoint(folder, tiny_data_dir):
    import torch

    from sncm.training.checkpoint import Checkpoint, save_checkpoint
    from sncm.training.config import DataConfig, TrainConfig
    from sncm.training.loss import LossConfig

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model, priors, loss = _train_tiny_policy(tiny_data_dir)
    finally:
        torch.set_num_threads(threads)
    path = folder / "tiny.pt"
    config = TrainConfig(
        data=DataConfig(train_dir=tiny_data_dir),
        out_dir=path.parent,
        steps=TINY_TRAIN_STEPS,
        model=model.cfg,
        loss=LossConfig(matching_weight=0.0, memory_capacity=TINY_MEMORY_CAPACITY),
    )
    save_checkpoint(
        path,
        Checkpoint(
            model=model.state_dict(),
            model_config=model.cfg,
            priors=priors,
            step=TINY_TRAIN_STEPS,
            config=config,
            metrics={"action_loss": loss},
        ),
    )
    return path


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory, tiny_checkpoint, tiny_val_dir):
    """Path of the bundle exported from ``tiny_checkpoint`` with ``val_dir=tiny_val_dir`` (fp32)."""
    from sncm.export import ExportConfig, export_bundle

    return _built_once(
        tmp_path_factory,
        "tiny_bundle",
        lambda d: export_bundle(
            tiny_checkpoint, d / "bundle", ExportConfig(val_dir=tiny_val_dir, version="tiny")
        ),
    )


@pytest.fixture(scope="session")
def tiny_int8_bundle(tmp_path_factory, tiny_checkpoint, tiny_val_dir):
    """Like ``tiny_bundle`` but also with int8 graphs (``int8=True``)."""
    from sncm.export import ExportConfig, export_bundle

    cfg = ExportConfig(val_dir=tiny_val_dir, version="tiny-int8", int8=True)
    return _built_once(
        tmp_path_factory, "tiny_int8", lambda d: export_bundle(tiny_checkpoint, d / "bundle", cfg)
    )


@pytest.fixture(scope="session", autouse=True)
def _reference_backend():
    """Servers the suite starts as subprocesses (sncm-bench --bundle, the study, the demo) serve on
    onnxruntime, the reference that the exact-parity tests compare against; ``auto`` would pick
    OpenVINO bf16 on a BF16 CPU. The OpenVINO backend has its own tests (tests/service/test_backends.py)."""
    old = os.environ.get("SNCM_BACKEND")
    os.environ["SNCM_BACKEND"] = "onnxruntime"
    yield
    if old is None:
        os.environ.pop("SNCM_BACKEND", None)
    else:
        os.environ["SNCM_BACKEND"] = old


@pytest.fixture(scope="session")
def in_process(tiny_bundle):
    """``tiny_bundle`` run directly in this process (the one bundle runner, onnxruntime): the reference
    the client and evaluation tests compare served answers with."""
    from sncm.runtime import BundleRunner

    return BundleRunner.load(tiny_bundle)


@pytest.fixture(scope="session")
def tiny_monitor_bundles(tmp_path_factory, tiny_checkpoint, tiny_val_dir):
    """{"healthy", "blind"}: ``tiny_checkpoint`` exported with a passage reference built from
    passage-shaped demonstrations (``write_passage_episodes``, 150 episodes, black frames), the blind
    one with every branch set to follow_lane's weights (``command_blind``). The reference is the
    default one (peaks, heading change and the window shift test): the tiny model trained with a
    decaying learning rate turns like its demonstrations (``_train_tiny_policy``)."""
    from sncm.export import ExportConfig, export_bundle
    from sncm.monitor import ReferenceConfig
    from sncm.training.synthetic import write_passage_episodes

    def build(root):
        write_passage_episodes(root / "demos", episodes=150, render=False)
        out = {}
        for name, blind in (("healthy", False), ("blind", True)):
            cfg = ExportConfig(
                val_dir=tiny_val_dir,
                reference_dir=root / "demos",
                version=name,
                command_blind=blind,
                reference=ReferenceConfig(),
            )
            out[name] = export_bundle(tiny_checkpoint, root / "bundles" / name, cfg)
        return out

    return _built_once(tmp_path_factory, "monitor_bundles", build)
