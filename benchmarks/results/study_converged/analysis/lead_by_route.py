"""Where the converged study's NoCrash-regular lead sits, from the committed episode records.

    python benchmarks/results/study_converged/analysis/lead_by_route.py > .../lead_by_route.txt

Per arm: failed episodes per test route (3 seeds x 4 weathers = 12 episodes a route); the paired
lead per seed with and without the five routes CIL fails nearly always (their left turns at the T
junctions A2 and C2, static_collisions.txt), and a t-interval over the three seed means (2 degrees
of freedom) beside the study's two-level bootstrap. Looked at after the result; not the endpoint.
"""

from __future__ import annotations

import gzip
import json
import statistics
from collections import Counter
from pathlib import Path

RUNS = Path(__file__).resolve().parents[1] / "runs"
ROUTES = (4, 7, 13, 21, 24)
T_975_DF2 = 4.303


def regular(run: str) -> list[dict]:
    rows = [json.loads(line) for line in gzip.open(RUNS / run / "nocrash" / "episodes.jsonl.gz")]
    return [r for r in rows if r["task"] == "regular" and r["condition"] == "training"]


def success(rows: list[dict], drop=()) -> tuple[float, int]:
    kept = [r for r in rows if r["index"] not in drop]
    return 100.0 * sum(bool(r["success"]) for r in kept) / len(kept), len(kept)


def main() -> None:
    data = {(a, s): regular(f"{a}-s{s}") for a in ("cil", "sncm") for s in (0, 1, 2)}
    print("NoCrash regular, test routes, training conditions; records: runs/<arm>-s<seed>/nocrash/")
    for arm in ("cil", "sncm"):
        fails = Counter(r["index"] for s in (0, 1, 2) for r in data[(arm, s)] if not r["success"])
        on = sum(fails[i] for i in ROUTES)
        print(f"\n{arm}: {sum(fails.values())} failed of 300; on routes {ROUTES}: {on} of 60")
        print("  failures per route: " + ", ".join(f"{i}: {n}" for i, n in sorted(fails.items())))
    for label, drop in (("all 25 routes", ()), (f"without routes {ROUTES}", ROUTES)):
        diffs = []
        print(f"\n{label}")
        for s in (0, 1, 2):
            c, n = success(data[("cil", s)], drop)
            m, _ = success(data[("sncm", s)], drop)
            diffs.append(m - c)
            print(f"  seed {s}: CIL {c:.1f} %, SNCM {m:.1f} % ({n} episodes each), SNCM - CIL {m - c:+.1f}")
        mean, sd = statistics.mean(diffs), statistics.stdev(diffs)
        half = T_975_DF2 * sd / len(diffs) ** 0.5
        print(
            f"  mean of the seed differences {mean:+.1f}; t-interval over 3 seeds [{mean - half:.1f}, {mean + half:.1f}]"
        )


if __name__ == "__main__":
    main()
