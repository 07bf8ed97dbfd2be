"""CIL's speed head through the bundle: perception's optional ``predicted_speed`` output, the runner,
``/act``'s ``predicted_speed`` field (what the driving agent's avoid-stopping rule reads)."""

from __future__ import annotations

import httpx
import numpy as np
import pytest
import torch

from sncm.export import ExportConfig, export_bundle
from sncm.frame import MAX_SPEED_MS, PREDICTED_SPEED
from sncm.manifest import PERCEPTION, load_bundle_manifest
from sncm.runtime import BundleRunner, RuntimeOptions, parity_frames
from sncm.steering import smoothed_prior
from sncm.training.checkpoint import Checkpoint, save_checkpoint
from sncm.training.config import DataConfig, TrainConfig
from sncm.training.loss import LossConfig
from sncm.training.model import ModelConfig, SNCMPolicy


@pytest.fixture(scope="module")
def speed_bundle(tmp_path_factory, tiny_data_dir, tiny_val_dir):
    torch.manual_seed(0)
    model = SNCMPolicy(ModelConfig(feature_dim=64, speed_head=True)).eval()
    rng = np.random.default_rng(0)
    priors = np.stack(
        [smoothed_prior(np.clip(rng.normal(m, 0.15, 5000), -1, 1)) for m in (0.0, -0.45, 0.45, 0.0)]
    )
    folder = tmp_path_factory.mktemp("speed")
    config = TrainConfig(
        data=DataConfig(train_dir=tiny_data_dir),
        out_dir=folder,
        steps=1,
        model=model.cfg,
        loss=LossConfig(memory_capacity=200),
    )
    ckpt = folder / "speed.pt"
    save_checkpoint(
        ckpt,
        Checkpoint(
            model=model.state_dict(),
            model_config=model.cfg,
            priors=torch.from_numpy(priors),
            step=1,
            config=config,
        ),
    )
    bundle = export_bundle(
        ckpt, folder / "bundle", ExportConfig(val_dir=tiny_val_dir, version="speed", int8=True)
    )
    return bundle, model


@pytest.mark.parametrize("int8", [False, True])
def test_perception_predicts_the_speed_heads_value(speed_bundle, int8):
    bundle, model = speed_bundle
    m = load_bundle_manifest(bundle)
    assert [t.name for t in m.graphs[PERCEPTION].outputs] == ["features", PREDICTED_SPEED]
    runner = BundleRunner.load(bundle, RuntimeOptions(int8=int8))
    assert runner.speed_output and runner.describe()["speed_output"] is True
    images, speeds = parity_frames(6)
    actions, predicted = runner.act_full(images, speeds, np.arange(6) % 4)
    assert predicted.shape == (6,) and (predicted >= 0).all()
    assert np.array_equal(actions, runner.act(images, speeds, np.arange(6) % 4))
    with torch.no_grad():
        conv = model.perception.conv_features(torch.from_numpy(images))
        _, img = model.perception.head(conv, torch.from_numpy(speeds).view(-1, 1))
        want = torch.relu(model.speed_head(img)).view(-1).numpy() * MAX_SPEED_MS
    assert np.allclose(predicted, want, atol=1e-3 if not int8 else 0.5)


def test_act_answers_carry_the_predicted_speed(speed_bundle, tiny_bundle):
    from tests.service.conftest import serve, settings_for

    bundle, _ = speed_bundle
    frame = parity_frames(1)[0][0]
    params = {"speed": 3.0, "command": "left"}
    headers = {"Content-Type": "application/octet-stream"}
    runner = BundleRunner.load(bundle)
    want = runner.act_full(frame[None], np.array([3.0], np.float32), np.array([1]))[1][0]
    with serve(settings_for(bundle)) as s:
        r = httpx.post(s.url + "/act", content=frame.tobytes(), params=params, headers=headers)
        assert r.status_code == 200 and abs(r.json()["predicted_speed"] - want) < 1e-4
    with serve(settings_for(tiny_bundle)) as s:  # a model without the head: null, not a guess
        r = httpx.post(s.url + "/act", content=frame.tobytes(), params=params, headers=headers)
        assert r.status_code == 200 and r.json()["predicted_speed"] is None


def test_oip_carries_the_predicted_speed_on_both_transports(speed_bundle):
    """The protocol's ``predicted_speed`` output (metadata, HTTP infer, gRPC ModelInfer) equals
    ``/act``'s field, so a client of either transport can run CIL's avoid-stopping rule."""
    pytest.importorskip("grpc", reason="the grpc extra (in dev: make test has it)")
    from sncm.clients import ActClient
    from sncm.clients.grpc_client import GrpcActClient
    from tests.service.conftest import serve, settings_for

    bundle, _ = speed_bundle
    images, speeds = parity_frames(3)
    commands = ["left", "right", "straight"]
    with serve(settings_for(bundle, grpc_port=0)) as s:
        target = f"127.0.0.1:{s.app.state.grpc_port}"
        with ActClient(s.url, binary=True) as http, GrpcActClient(target) as grpc_client:
            meta = http.model_metadata()
            assert PREDICTED_SPEED in [o["name"] for o in meta["outputs"]]
            assert PREDICTED_SPEED in [o.name for o in grpc_client.model_metadata().outputs]
            for i, c in enumerate(commands):
                a = http.act(images[i], float(speeds[i]), c)
                b = grpc_client.act(images[i], float(speeds[i]), c)
                assert a.predicted_speed is not None and b.predicted_speed == pytest.approx(
                    a.predicted_speed, abs=1e-5
                )
            r = httpx.post(  # HTTP OIP, JSON form, no outputs named: every output the bundle has
                s.url + "/v2/models/sncm/infer",
                json={
                    "inputs": [
                        {
                            "name": "image",
                            "datatype": "UINT8",
                            "shape": [1, 88, 200, 3],
                            "data": images[0].ravel().tolist(),
                        },
                        {"name": "speed", "datatype": "FP32", "shape": [1, 1], "data": [float(speeds[0])]},
                        {"name": "command", "datatype": "INT32", "shape": [1], "data": [3]},
                    ]
                },
            )
            assert r.status_code == 200, r.text
            outs = {o["name"]: o["data"] for o in r.json()["outputs"]}
            first = http.act(images[0], float(speeds[0]), "left")
            assert sorted(outs) == ["action", "consistency", PREDICTED_SPEED]
            assert outs[PREDICTED_SPEED][0] == pytest.approx(first.predicted_speed, abs=1e-5)
