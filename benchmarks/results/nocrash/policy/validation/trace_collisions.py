"""Why NoCrash recipe version 1's policy collides on the validation routes: re-drive the first N
weather-1 episodes of this folder's records that ended in a collision, with the bundle in process
(onnxruntime), and print the last 3 s before the impact: ego speed, the policy's throttle and brake
(post-processed as sncm-bench does), the expert's throttle and brake on the same state, the expert's
free gap ahead, whether the world lets the ego into the next junction, the junction it is in, and the
speed head's prediction. Output: collision_traces.txt.

    python benchmarks/results/nocrash/policy/validation/trace_collisions.py 6
"""
import gzip, json, math, sys
from pathlib import Path
import numpy as np
from sncm.evaluation.nocrash import NoCrashProtocol, build_episodes, COLLISION_THRESHOLDS
from sncm.evaluation.harness import Scene, collision_impact, goal_reached
from sncm.simulator.collect import PolicyDriver
B = Path('benchmarks/results/nocrash/policy/bundle')
HERE = Path(__file__).parent
rec = HERE / 'episodes.jsonl.gz'
rows = [json.loads(l) for l in (gzip.open(rec, 'rt') if rec.exists() else open(HERE / 'episodes.jsonl'))]
bad = [r['id'] for r in rows if r['ended'] == 'collision' and r['weather'] == 1][: int(sys.argv[1])]
proto = NoCrashProtocol(split='validation', repetitions=1, conditions=('training',), tasks=('regular', 'dense'))
specs = {s.id: s for s in build_episodes(proto)}
scene = Scene(); drv = PolicyDriver(B)
for eid in bad:
    spec = specs[eid]; sim = scene.simulator(spec.town)
    obs = sim.reset(seed=spec.seed, start=spec.start, goal=spec.goal, n_vehicles=spec.n_vehicles,
                    n_pedestrians=spec.n_pedestrians, weather=spec.weather)
    ex = sim.expert(); w = sim.world; hist = []
    for t in range(int(spec.time_budget_s / w.cfg.dt)):
        obs = obs._replace(frame=sim.render()); before = obs
        c = drv(obs); e = ex(obs)
        hist.append((round(obs.speed,2), round(c.throttle,2), round(c.brake,2), round(e.throttle,2), round(e.brake,2), round(min(ex.gap_ahead(),99),1), w.may_enter_next_junction(), int(w.town.roadmap.junction_at(w.ego.x, w.ego.y)), round(drv.predicted_speed or -1,2)))
        obs = sim.step(c)
        if obs.info.collided and collision_impact(before, obs, COLLISION_THRESHOLDS):
            t_ = w.traffic; ego = w.ego
            d = np.hypot(t_.x - ego.x, t_.y - ego.y) if t_.n else np.array([99.])
            k = int(np.argmin(d)); rel = (math.degrees(t_.h[k] - ego.heading) + 180) % 360 - 180 if t_.n else None
            bearing = (math.degrees(math.atan2(t_.y[k]-ego.y, t_.x[k]-ego.x) - ego.heading) + 180) % 360 - 180
            print(eid, 'v_other', round(float(t_.v[k]),1), 'cmd', obs.command, 'nearest car d=%.1f heading_rel=%s bearing=%.0f' % (d[k], None if rel is None else round(rel), bearing))
            print('  last 3 s (speed, thr, brk | expert thr, brk, gap, may_enter, junction, predspeed):')
            for h in hist[-30::3]: print('   ', h)
            break
