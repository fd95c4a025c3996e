#!/usr/bin/env bash
# Imports the PD, reflex and VCR/CCR parameter sets fitted to the five NBDL runs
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
post 1635 pd 0.4689 '{"k_p":0.0,"k_d":2.0,"tau":0.0008}'
post 1635 reflex 0.5037 '{"stim_max":1.0,"delta_eps_lim":0.0006,"tau":0.0001}'
post 1635 vcr-ccr 0.4562 '{"k_p_vcr":0.0059,"k_i_vcr":0.0,"k_d_vcr":1.8464,"k_p_ccr":0.0,"k_i_ccr":16.2647,"k_d_ccr":0.0}'
post 1636 pd 0.3871 '{"k_p":0.8278,"k_d":0.7055,"tau":0.021}'
post 1636 reflex 0.3993 '{"stim_max":0.9138,"delta_eps_lim":0.0035,"tau":0.0192}'
post 1636 vcr-ccr 0.3909 '{"k_p_vcr":0.0309,"k_i_vcr":0.2251,"k_d_vcr":0.0162,"k_p_ccr":280.73,"k_i_ccr":6331.6059,"k_d_ccr":87.2131}'
post 1637 pd 0.3332 '{"k_p":1.4059,"k_d":0.7876,"tau":0.0182}'
post 1637 reflex 0.3261 '{"stim_max":1.0,"delta_eps_lim":0.0,"tau":0.0019}'
post 1637 vcr-ccr 0.3270 '{"k_p_vcr":1.1386,"k_i_vcr":46.1851,"k_d_vcr":0.0,"k_p_ccr":830.3173,"k_i_ccr":9997.7055,"k_d_ccr":0.2039}'
post 1638 pd 0.4553 '{"k_p":0.0,"k_d":2.0,"tau":0.0067}'
post 1638 reflex 0.4699 '{"stim_max":1.0,"delta_eps_lim":0.0001,"tau":0.0321}'
post 1638 vcr-ccr 0.4466 '{"k_p_vcr":0.0,"k_i_vcr":0.0,"k_d_vcr":0.0246,"k_p_ccr":0.0391,"k_i_ccr":174.2808,"k_d_ccr":0.0118}'
post 1639 pd 0.4677 '{"k_p":0.0,"k_d":0.9744,"tau":0.0}'
post 1639 reflex 0.4830 '{"stim_max":1.0,"delta_eps_lim":0.0077,"tau":0.0172}'
post 1639 vcr-ccr 0.4308 '{"k_p_vcr":0.0,"k_i_vcr":0.0,"k_d_vcr":0.0227,"k_p_ccr":597.021,"k_i_ccr":5351.6039,"k_d_ccr":0.0}'
kill $SERVER; wait $SERVER 2>/dev/null || true
mkdir -p out
for c in pd reflex vcr-ccr; do
  for n in bounds zscore; do
    "$COLLIC" cluster --db "$DIR/nbdl.db" --controller "$c" --normalise "$n" --seed 1 -o "out/nbdl-clusters-$c-$n.json"
  done
done
"$COLLIC" cluster --db "$DIR/nbdl.db" --controller pd --seed 1 --fleet-size 1000 --format csv -o out/nbdl-fleet-pd.csv
