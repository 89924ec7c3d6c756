#!/usr/bin/env bash
# Re-make every sample log and its golden report, on purpose. Run from the repository root:
#   bash sample_logs/make_samples.sh
# Each command is the one sample_logs/README.md names for its log.
set -euo pipefail
cd "$(dirname "$0")/.."
out=sample_logs
rm -f "$out"/*.mcap "$out"/*.golden.json

trial record --plan paper-fig2 -o "$out/paper-fig2.mcap"
trial record --plan paper-fig3 -o "$out/paper-fig3.mcap"
trial record --plan paper-fig4 -o "$out/paper-fig4.mcap"
trial record --plan site-specific --duration 40 -o "$out/site-specific.mcap"
trial record --plan theorem2 --duration 45 -o "$out/theorem2.mcap"
trial record --plan theorem2-above --duration 45 -o "$out/theorem2-above.mcap"

# A recording cut short: paced as live, killed with SIGKILL once the file holds 13 s of the
# trial (an unfinished file with the first step at 10 s and its settling; a fixed wait gave
# as little as 1 s when start-up was slow on a busy machine).
trial record --plan paper-fig2 --speed 1 -o "$out/killed-paper-fig2.mcap" &
pid=$!
until python -c "import sys; from pipeline.loader import load
sys.exit(len(load(sys.argv[1]).state) < 13000)" "$out/killed-paper-fig2.mcap" 2>/dev/null; do
    sleep 1
done
kill -KILL "$pid"
wait "$pid" || true

# Over the bus: the simulated rig on python-can's virtual bus, recorded through the DBC.
trial record --source can --interface virtual --emulate --plan paper-fig2 --duration 25 \
    -o "$out/can-paper-fig2.mcap"

trial regress "$out" --update
