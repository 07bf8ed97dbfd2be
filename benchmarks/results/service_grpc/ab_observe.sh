cd "$(git rev-parse --show-toplevel)"
B=benchmarks/results/nocrash/policy_v3/bundle
run() { # $1 = variant
  PORT=$((8800 + RANDOM % 100))
  if [ "$1" = plain ]; then
    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/sncm-serve --bundle $B --port $PORT --threads 1 --max-wait-ms 0 --log-level warning > "${TMPDIR:-/tmp}"/ab_srv.log 2>&1 &
  else
    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python -c "
import sncm.service.dataplane as d
d.DataPlane._observe = lambda self, results: None
from sncm.service.cli import main
main(['--bundle', '$B', '--port', '$PORT', '--threads', '1', '--max-wait-ms', '0', '--log-level', 'warning'])" > "${TMPDIR:-/tmp}"/ab_srv.log 2>&1 &
  fi
  SRV=$!
  for i in $(seq 80); do curl -fs localhost:$PORT/v2/health/ready >/dev/null 2>&1 && break; sleep 0.5; done
  taskset -c 1 .venv/bin/python benchmarks/bench_service.py --loadgen --port $PORT --pin --clients 1 --seconds 8 --form binary > "${TMPDIR:-/tmp}"/ab_load.json
  kill $SRV; wait $SRV 2>/dev/null
  python3 -c "
import json; d=json.load(open('"${TMPDIR:-/tmp}"/ab_load.json')); lat=sorted(d['latencies']); print('$1', round(len(lat)/8,1), 'req/s  p50 ms', round(1000*lat[len(lat)//2],3), 'errors', d['n_errors'])"
}
for r in 1 2 3; do run plain; run no_observe; done
