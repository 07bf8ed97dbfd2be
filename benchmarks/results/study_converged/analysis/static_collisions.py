"""Where the NoCrash-regular episodes that hit static scenery ended, per arm (a question asked after the
study's result was known: a description of its records, not one of its endpoints).

    python benchmarks/results/study_converged/analysis/static_collisions.py > .../static_collisions.txt

Reads the end-point jobs' NoCrash rows (``runs/<arm>-s<seed>/nocrash/episodes.jsonl.gz`` of this
folder). For every failed regular episode whose impact was with static scenery (``impact.kind`` ==
``other``: trees, poles, buildings), the last junction of its route the car reached (kind, command,
exit; ``no_exit`` = the episode ended inside that junction); then every junction passage of the
regular episodes by (kind, command) and the exit it took.
"""

from __future__ import annotations

import collections
import gzip
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
ARMS, SEEDS = ("cil", "sncm"), (0, 1, 2)


def regular_episodes(arm: str, seed: int) -> list[dict]:
    path = HERE / "runs" / f"{arm}-s{seed}" / "nocrash" / "episodes.jsonl.gz"
    with gzip.open(path, "rt") as f:
        rows = [json.loads(line) for line in f]
    return [r for r in rows if r.get("record") == "episode" and r["task"] == "regular"]


def main() -> None:
    print("NoCrash regular, test routes, training conditions; seeds 0-2 pooled (300 episodes per arm)\n")
    print("## Failed episodes whose impact was with static scenery, by the last junction reached\n")
    for arm in ARMS:
        where: collections.Counter = collections.Counter()
        by_seed: collections.Counter = collections.Counter()
        nodes: dict[tuple, set] = collections.defaultdict(set)
        for seed in SEEDS:
            for r in regular_episodes(arm, seed):
                if r["success"] or (r.get("impact") or {}).get("kind") != "other":
                    continue
                j = r["junctions"][-1] if r["junctions"] else {"kind": "-", "command": "-", "exit": "-"}
                key = (j["kind"], j["command"], j["exit"])
                where[key] += 1
                by_seed[seed] += 1
                nodes[key].add(j.get("node", "-"))
        total = sum(where.values())
        seeds = ", ".join(f"s{s} {by_seed[s]}" for s in SEEDS)
        print(f"{arm}: {total} episodes ({seeds})")
        for (kind, command, exit_), n in where.most_common():
            print(
                f"  {kind:7s} {command:12s} exit {exit_:8s} {n:3d}   at {', '.join(sorted(nodes[(kind, command, exit_)]))}"
            )
        print()
    print("## Every junction passage of the regular episodes, by its exit\n")
    exits: dict[str, dict[tuple, collections.Counter]] = {
        a: collections.defaultdict(collections.Counter) for a in ARMS
    }
    for arm in ARMS:
        for seed in SEEDS:
            for r in regular_episodes(arm, seed):
                for j in r["junctions"]:
                    exits[arm][(j["kind"], j["command"])][j["exit"]] += 1
    for key in sorted(set(exits["cil"]) | set(exits["sncm"])):
        for arm in ARMS:
            c = exits[arm][key]
            n = sum(c.values())
            text = ", ".join(f"{e} {v}" for e, v in c.most_common())
            print(f"{key[0]:7s} {key[1]:12s} {arm:5s} {n:4d} passages: {text}")
    print()


if __name__ == "__main__":
    main()
