cd "$(git rev-parse --show-toplevel)"
B=benchmarks/results/nocrash/policy_v3/bundle
T=${TMPDIR:-/tmp}
run() { # $1 = variant: plain, or inline (a lone job runs on the event loop when the worker is idle)
  PORT=$((8800 + RANDOM % 100))
  OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python -c "
import sys
import sncm.service.batcher as b
if '$1' == 'inline':
    orig = b.MicroBatcher.submit
    async def submit(self, payload, n):
        with self._cond:
            idle = not self._queue and self._busy_since is None and not self._stopping
            if idle:
                self._busy_since = b.time.perf_counter()
        if not idle:
            return await orig(self, payload, n)
        try:
            job = b.Job(payload, n, None, None)
            results = self._runner([job])
        finally:
            self._busy_since = None
        if self._after_delivery is not None:
            self._after_delivery(results)
        return results[0]
    b.MicroBatcher.submit = submit
from sncm.service.cli import main
main(['--bundle', '$B', '--port', '$PORT', '--threads', '1', '--max-wait-ms', '0', '--log-level', 'warning'])" > $T/ab_srv.log 2>&1 &
  SRV=$!
  for i in $(seq 80); do curl -fs localhost:$PORT/v2/health/ready >/dev/null 2>&1 && break; sleep 0.5; done
  taskset -c 1 .venv/bin/python benchmarks/bench_service.py --loadgen --port $PORT --pin --clients 1 --seconds 8 --form binary > $T/ab_load.json
  kill $SRV; wait $SRV 2>/dev/null
  python3 -c "
import json; d=json.load(open('$T/ab_load.json')); lat=sorted(d['latencies']); print('$1', round(len(lat)/8,1), 'req/s  p50 ms', round(1000*lat[len(lat)//2],3), 'errors', d['n_errors'])"
}
for r in $(seq ${PAIRS:-3}); do run plain; run inline; done
