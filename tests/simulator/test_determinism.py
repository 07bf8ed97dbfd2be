"""The same seed gives the same episode, frame for frame; another seed gives another one."""

from __future__ import annotations

import numpy as np

from sncm.simulator.simulator import Simulator


def episode(sim: Simulator, seed: int, steps: int = 40):
    obs = sim.reset(
        seed=seed, n_vehicles=15, n_pedestrians=40, weather=6
    )  # rain: streaks and noise are random
    expert = sim.expert()
    frames, states = [obs.frame], []
    for _ in range(steps):
        obs = sim.step(expert(obs))
        frames.append(obs.frame)
        states.append(
            (
                obs.info.position,
                obs.speed,
                obs.command,
                sim.world.traffic.x.copy(),
                sim.world.pedestrians.xy.copy(),
            )
        )
    return np.stack(frames), states


def same_states(a, b) -> bool:
    return all(
        p == q and v == w and c == d and np.array_equal(tx, ux) and np.array_equal(px, qx)
        for (p, v, c, tx, px), (q, w, d, ux, qx) in zip(a, b, strict=True)
    )


def test_same_seed_same_episode():
    one, two = Simulator("town02"), Simulator("town02")
    f1, s1 = episode(one, seed=5)
    f2, s2 = episode(two, seed=5)
    assert np.array_equal(f1, f2)
    assert same_states(s1, s2)
    f3, s3 = episode(one, seed=5)  # a reused simulator repeats it too
    assert np.array_equal(f1, f3) and same_states(s1, s3)


def test_another_seed_another_episode():
    sim = Simulator("town02")
    f1, s1 = episode(sim, seed=5, steps=5)
    f2, s2 = episode(sim, seed=6, steps=5)
    assert not np.array_equal(f1, f2)
    assert s1[0][0] != s2[0][0]
