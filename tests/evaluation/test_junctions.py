"""The junction test: the probe set of each town, scoring on scripted drivers whose answers follow
from the layout (expert, always-straight, always-left, stop-in-the-junction, over-the-kerb), the
CLI with resume and its run key, and the CoRL harness's no-exit / off-road passages."""

from __future__ import annotations

import json
from collections import Counter

import pytest

from sncm.evaluation.bench import main
from sncm.evaluation.harness import ExpertDriver, Scene, run_episode
from sncm.evaluation.junctions import approaches, build_probes, run_probe, summarise_probes
from sncm.evaluation.metrics import confusion_of
from sncm.evaluation.protocol import EpisodeSpec, pose_pairs, time_budget_s
from sncm.evaluation.records import ProbeRecord
from sncm.evaluation.runner import DriverSpec, ResultsFileError, run_episodes
from sncm.evaluation.scripted import StopInJunctionDriver, StraightDriver, scripted_driver
from sncm.simulator.lanes import Turn
from sncm.simulator.town import load_town
from sncm.stats import wilson


@pytest.fixture(scope="module")
def probes():
    return build_probes(("new_town",), weathers=(1,))  # town02, one weather: every approach once


@pytest.fixture(scope="module")
def scene():
    return Scene()


def _run(probes, driver, scene):
    return {p.id: run_probe(p, driver, scene).to_row() for p in probes}


@pytest.mark.parametrize("town", ["town01", "town02"])
def test_every_approach_with_every_allowed_command(town):
    lay = load_town(town).layout
    got = Counter((a["node"], a["approach"]) for a in approaches(load_town(town)))
    for n in range(len(lay.nodes)):
        deg = lay.degree(n)
        arms = [a for (node, a) in got if node == n]
        assert len(arms) == deg  # every arm is an approach
        for arm in arms:
            assert got[(n, arm)] == {2: 1, 3: 2, 4: 3}[deg]  # exits: all but the way back
    kinds = Counter(
        p.kind for p in build_probes(("training",) if town == "town01" else ("new_town",), weathers=(1,))
    )
    n_t = sum(lay.degree(n) == 3 for n in range(len(lay.nodes)))
    assert (
        kinds["T_stem"] == 2 * n_t and kinds["T_side"] == 4 * n_t
    )  # one stem and two sides, two commands each
    assert kinds["X"] == 12 * sum(lay.degree(n) == 4 for n in range(len(lay.nodes)))


def test_probe_start_and_commands(probes, scene):
    rec = _run(probes[:6], ExpertDriver(), scene)
    for p in probes[:6]:
        r = rec[p.id]
        assert p.start_speed > 2.0  # it arrives at a normal speed, not from standstill
        assert p.command in r["commands_given"]  # the route gave the probe's command on the way in
        if p.kind == "corner":
            assert r["commands_given"] == ["follow_lane"]


def test_expert_follows_every_command(probes, scene):
    recs = list(_run(probes, ExpertDriver(), scene).values())
    s = summarise_probes(recs)["all"]
    assert s["overall"]["followed"] == len(probes) and all(r["lane_kept"] for r in recs)
    lo, hi = s["overall"]["follow_ci95"]
    assert hi == 1.0 and 0.9 < lo < 1.0


def test_always_straight_and_over_the_kerb(probes, scene):
    recs = _run(probes, StraightDriver(), scene)
    for p in probes:
        r = recs[p.id]
        if p.kind in ("T_stem", "corner"):  # no straight arm: over the kerb, which is no arm at all
            assert (r["exit"], r["outcome"]) == ("off_road", "off_road"), p.id
        elif p.command == "straight":
            assert r["outcome"] == "followed", p.id
        else:  # X or T side with a turn command: straight on is the wrong exit
            assert (r["exit"], r["outcome"]) == ("straight", "wrong_exit"), p.id
    conf = summarise_probes(list(recs.values()))["all"]["confusion"]
    assert (
        conf["right"]["right"] == 0
        and conf["right"]["off_road"] == sum(p.kind == "T_stem" for p in probes) / 2
    )


def test_always_left(probes, scene):
    recs = _run(probes, scripted_driver("left"), scene)
    lanes = load_town("town02").lanes
    for p in probes:
        turns = {lanes.pieces[c].turn for c in lanes.successors[p.start_piece]}
        want = Turn.LEFT if Turn.LEFT in turns else (Turn.STRAIGHT if Turn.STRAIGHT in turns else Turn.RIGHT)
        assert recs[p.id]["exit"] == want.value, p.id
        assert recs[p.id]["followed"] == (want.value == p.expected_exit)
    s = summarise_probes(list(recs.values()))["all"]["by_command"]
    # every junction that offers 'right' also offers left or straight, so a right command is never followed;
    # corners have one way on, so follow_lane always is
    assert (
        s["left"]["follow_rate"] == 1.0
        and s["right"]["followed"] == 0
        and s["follow_lane"]["follow_rate"] == 1.0
    )


def test_stop_in_the_junction_is_no_exit(probes, scene):
    some = [p for p in probes if p.kind in ("X", "T_side")][:4]
    recs = _run(some, StopInJunctionDriver(), scene)
    assert {r["outcome"] for r in recs.values()} == {"no_exit"}
    assert {r["ended"] for r in recs.values()} == {"timeout"}


def test_wilson_interval():
    assert wilson(0, 0) is None
    lo, hi = wilson(5, 10)
    assert lo < 0.5 < hi and hi - lo == pytest.approx(2 * (0.5 - lo))
    assert wilson(10, 10)[1] == 1.0 and wilson(0, 10)[0] == 0.0


def test_cli_outputs_resume_and_run_key(tmp_path, capsys):
    args = [
        "junctions",
        "--policy",
        "straight",
        "--conditions",
        "new_town",
        "--weathers",
        "1",
        "--workers",
        "1",
        "--no-progress",
        "--out",
        str(tmp_path / "j"),
    ]
    assert main(args) == 0
    doc = json.loads((tmp_path / "j" / "junctions.json").read_text())
    assert doc["format"] == "sncm-junctions/1" and doc["finished"] == doc["probes_total"] > 0
    md = (tmp_path / "j" / "junctions.md").read_text()
    assert "| command \\ exit |" in md and "T from its stem" in md
    assert (tmp_path / "j" / "junctions.png").stat().st_size > 10_000
    assert main(args) == 0  # everything there: nothing runs again
    again = json.loads((tmp_path / "j" / "junctions.json").read_text())
    assert again["resumed"] == doc["probes_total"] and again["summary"] == doc["summary"]
    # the same probes under another run key (other settings) are refused, not reused
    specs = build_probes(("new_town",), weathers=(1,))
    with pytest.raises(ResultsFileError, match="other settings"):
        run_episodes(
            specs,
            DriverSpec("scripted", "scripted-straight", script="straight"),
            policy="scripted-straight",
            results_path=tmp_path / "j" / "probes.jsonl",
            run_key="another",
            episode_fn=run_probe,
            kind=ProbeRecord,
            progress=False,
        )
    capsys.readouterr()
    assert main(["junctions", "--policy", "expert", "--weathers", "99", "--out", str(tmp_path / "k")]) == 2
    assert "no probes" in capsys.readouterr().err


def _one_turn_episode(town: str) -> EpisodeSpec:
    r = next(r for r in pose_pairs(load_town(town), "one_turn", 25, seed=0) if r.n_junctions >= 1)
    return EpisodeSpec(
        id="training/one_turn/w01/e000",
        condition="training",
        task="one_turn",
        town=town,
        weather=1,
        index=0,
        start=r.start_index,
        goal=r.goal_index,
        seed=0,
        n_vehicles=0,
        n_pedestrians=0,
        route_length_m=r.length,
        n_turns=r.n_turns,
        time_budget_s=time_budget_s(r.length),
    )


def test_corl_passage_that_never_exits_is_counted(scene):
    spec = _one_turn_episode("town01")
    rec = run_episode(spec, StopInJunctionDriver(), scene).to_row()
    assert rec["junctions"][-1]["exit"] == "no_exit" and rec["planned_junctions"] >= 1
    conf = confusion_of([rec])
    assert conf[rec["junctions"][-1]["command"]]["no_exit"] == 1  # counted, as a mismatch
    ok = run_episode(spec, ExpertDriver(), scene).to_row()
    assert all(j["exit"] not in ("no_exit", "off_road") for j in ok["junctions"])


def test_bench_resume_key_refuses_other_settings(tmp_path):
    """Episodes run with one outcome-changing setting are never reused under another."""
    from sncm.clients.agent import PostProcessConfig
    from sncm.evaluation.bench import benchmark, run_key
    from sncm.evaluation.protocol import Protocol

    proto = Protocol(tasks=("straight",), conditions=("new_town_weather",), episodes=1)
    benchmark(proto, DriverSpec("expert", "expert"), tmp_path, workers=1, progress=False)
    again = benchmark(proto, DriverSpec("expert", "expert"), tmp_path, workers=1, progress=False)
    assert again["resumed"] == again["finished"] == 2
    with pytest.raises(ResultsFileError, match="other settings"):
        benchmark(
            Protocol(tasks=("straight",), conditions=("new_town_weather",), episodes=1, nocrash=True),
            DriverSpec("expert", "expert"),
            tmp_path,
            workers=1,
            progress=False,
        )
    http = DriverSpec("http", "p", url="http://127.0.0.1:1")
    capped = DriverSpec("http", "p", url="http://127.0.0.1:1", post=PostProcessConfig(speed_cap=5.0))
    info = {"source_checkpoint_sha256": "a" * 64, "int8": False, "model_version": "1"}
    keys = {
        run_key(http, info),
        run_key(capped, info),
        run_key(http, {**info, "source_checkpoint_sha256": "b" * 64}),
        run_key(http, {**info, "int8": True}),
        run_key(http, info, traffic_scale=0.5),
    }
    assert len(keys) == 5  # speed cap, bundle sha256, int8 and traffic scale each change the key


class _EarlyLeft:
    """Turns left at once, long before the junction: over the kerb, never into the junction area."""

    name, needs_frames = "early-left", False

    def begin(self, sim):
        pass

    def control(self, obs):
        from sncm.simulator.kinematics import Control

        return Control(-0.5, 0.3 if obs.speed < 5 else 0.0, 0.0)


def test_a_corner_cut_before_the_junction_is_off_road(probes, scene):
    p = next(p for p in probes if p.kind == "T_side" and p.command == "left")
    r = run_probe(p, _EarlyLeft(), scene).to_row()
    assert r["outcome"] == "off_road" and not r["entered_junction"] and r["infractions"]["off_road"] >= 1
