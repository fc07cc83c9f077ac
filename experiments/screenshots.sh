#!/usr/bin/env bash
# Regenerates the dashboard screenshots of the README (docs/screenshots/*.png) from a real run:
# the quickstart sweep (12 jobs, DAE against eDAE on a C5 system, about 2 minutes on 2 cores
# with a release build), then `dha dashboard` on its database, photographed with headless
# Chromium. Run from the repository's root:
#   cargo build --release && experiments/screenshots.sh
# Environment: DHA (the dha binary, default target/release/dha), CHROME (default chromium),
# OUT (default docs/screenshots).
set -euo pipefail
cd "$(dirname "$0")/.."
DHA="${DHA:-target/release/dha}"
CHROME="${CHROME:-chromium}"
OUT="${OUT:-docs/screenshots}"
command -v "$CHROME" > /dev/null || { echo "no $CHROME: apt-get install -y chromium, or set CHROME" >&2; exit 1; }
[[ -x "$DHA" ]] || { echo "no $DHA: cargo build --release, or set DHA" >&2; exit 1; }
work=$(mktemp -d)
trap 'kill "${dashboard:-0}" 2> /dev/null || true; rm -rf "$work"' EXIT
db="$work/results.db"
"$DHA" run experiments/sweeps/quickstart.toml --workers 2 --db "$db" --no-figures
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$DHA" dashboard --db "$db" --listen "127.0.0.1:$port" > "$work/dashboard.log" 2>&1 &
dashboard=$!
for _ in $(seq 100); do
  curl -fsS "http://127.0.0.1:$port/api/sweeps" > /dev/null 2>&1 && break
  sleep 0.1
done
# The job with the lowest test loss of the eDAE, and a DAE job of the same settings, to compare.
best=$("$DHA" results --db "$db" --sweep quickstart --format json \
  | python3 -c 'import json, sys
jobs = json.load(sys.stdin)
done = [j for j in jobs if j["result"]]
edae = min((j for j in done if j["model"] == "edae"), key=lambda j: j["result"]["state_pred_loss"])
dae = next(j for j in done if j["model"] == "dae" and j["train_ratio"] == edae["train_ratio"] and j["seed"] == edae["seed"])
print(edae["job_id"], dae["job_id"])')
read -r edae dae <<< "$best"
mkdir -p "$OUT"
shoot() {
  "$CHROME" --headless=new --no-sandbox --disable-gpu --hide-scrollbars --window-size=1280,900 \
    --virtual-time-budget=6000 --screenshot="$OUT/$1.png" "http://127.0.0.1:$port/$2" > /dev/null 2>&1
  echo "$OUT/$1.png: #${2#\#}"
}
shoot sweeps "#/sweeps"
shoot sweep "#/sweep/1"
shoot job "#/job/$edae"
shoot compare "#/compare?jobs=$dae,$edae"
shoot workers "#/workers"
