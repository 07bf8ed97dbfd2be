cd "$(git rev-parse --show-toplevel)"
B=benchmarks/results/nocrash/policy_v3/bundle
T=${TMPDIR:-/tmp}
APPDIR=${APPDIR:?a folder holding gapp.py (see granian_vs_uvicorn.txt)}
run() { # $1 = uvicorn (sncm-serve as shipped) or granian (the same ASGI app under Granian 2.8.10, one worker)
  PORT=$((8800 + RANDOM % 100))
  if [ "$1" = uvicorn ]; then
    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/sncm-serve --bundle $B --port $PORT --threads 1 --max-wait-ms 0 --log-level warning > $T/ab_srv.log 2>&1 &
  else
    SNCM_BUNDLE=$B SNCM_THREADS=1 SNCM_MAX_WAIT_MS=0 SNCM_PORT=$PORT OMP_NUM_THREADS=1 PYTHONPATH=$APPDIR taskset -c 0 \
      .venv/bin/granian --interface asgi --factory --host 127.0.0.1 --port $PORT --workers 1 --loop uvloop --no-ws --log-level warning gapp:app > $T/ab_srv.log 2>&1 &
  fi
  SRV=$!
  for i in $(seq 80); do curl -fs localhost:$PORT/v2/health/ready >/dev/null 2>&1 && break; sleep 0.5; done
  taskset -c 1 .venv/bin/python benchmarks/bench_service.py --loadgen --port $PORT --pin --clients ${CLIENTS:-1} --seconds 8 --form binary > $T/ab_load.json
  kill $SRV; wait $SRV 2>/dev/null
  python3 -c "
import json; d=json.load(open('$T/ab_load.json')); lat=sorted(d['latencies']); print('$1', round(len(lat)/8,1), 'req/s  p50 ms', round(1000*lat[len(lat)//2],3), 'errors', d['n_errors'])"
}
for r in $(seq ${PAIRS:-3}); do run uvicorn; run granian; done
