#!/usr/bin/env bash
# Imports the PD and reflex parameter sets fitted to the five NBDL runs
# (docs/validation.md, section 2) into a fresh database through
# `POST /parameter-sets`, then clusters them with `collic cluster`.
# Usage: scripts/nbdl-clusters.sh [collic binary]   (from the repository root)
set -euo pipefail
COLLIC=${1:-target/debug/collic}
DIR=$(mktemp -d)
PORT=${PORT:-18731}
"$COLLIC" serve --db "$DIR/nbdl.db" --bind "127.0.0.1:$PORT" --workers 1 >"$DIR/serve.log" 2>&1 &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true; [ -n "${KEEP:-}" ] || rm -rf "$DIR"' EXIT
for _ in $(seq 50); do curl -sf "http://127.0.0.1:$PORT/healthz" >/dev/null && break; sleep 0.2; done
post() { # run controller cost parameters-json
  curl -sf -o /dev/null -X POST "http://127.0.0.1:$PORT/parameter-sets" -H 'content-type: application/json' \
    -d "{\"subject\":\"nbdl-$1\",\"controller\":\"$2\",\"cost\":$3,\"parameters\":$4,\"model_id\":\"hyoid-1.2-impact\",\"model_version\":\"1.2\",\"provenance\":{\"source\":\"docs/validation.md NBDL table\",\"scenario\":\"nbdl-frontal\",\"run\":\"$1\"}}"
}
post 1635 pd 0.5473 '{"k_p":0.0000,"k_d":2.0000,"tau":0.0000}'
post 1636 pd 0.4653 '{"k_p":0.3225,"k_d":0.6695,"tau":0.0213}'
post 1637 pd 0.5392 '{"k_p":0.1573,"k_d":0.4227,"tau":0.0148}'
post 1638 pd 0.5674 '{"k_p":0.0000,"k_d":2.0000,"tau":0.0069}'
post 1639 pd 0.5148 '{"k_p":0.0443,"k_d":0.2611,"tau":0.0000}'
post 1635 reflex 0.5557 '{"stim_max":1.0000,"delta_eps_lim":0.0005,"tau":0.0353}'
post 1636 reflex 0.4731 '{"stim_max":0.9515,"delta_eps_lim":0.0054,"tau":0.0160}'
post 1637 reflex 0.5342 '{"stim_max":1.0000,"delta_eps_lim":0.0000,"tau":0.0019}'
post 1638 reflex 0.5468 '{"stim_max":1.0000,"delta_eps_lim":0.0000,"tau":0.0510}'
post 1639 reflex 0.5258 '{"stim_max":1.0000,"delta_eps_lim":0.0000,"tau":0.0029}'
kill $SERVER; wait $SERVER 2>/dev/null || true
mkdir -p out
for c in pd reflex; do
  for n in bounds zscore; do
    "$COLLIC" cluster --db "$DIR/nbdl.db" --controller "$c" --normalise "$n" --seed 1 -o "out/nbdl-clusters-$c-$n.json"
  done
done
"$COLLIC" cluster --db "$DIR/nbdl.db" --controller pd --seed 1 --fleet-size 1000 --format csv -o out/nbdl-fleet-pd.csv
