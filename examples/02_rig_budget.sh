#!/bin/sh
# Measure a rig's inductance error budget at rest, then simulate the paper's Fig. 7 protocol with that budget
# to see what the observer will make of it before running the real protocol.
# Run from the repository root:  sh examples/02_rig_budget.sh [REST.csv] [OUTDIR]
# Without REST.csv the simulated rig's own rest recording stands in for a real one.
set -eu
PTCA=${PTCA:-ptca}
command -v "$PTCA" >/dev/null 2>&1 || PTCA=.venv/bin/ptca
REST=${1:-}
OUT=${2:-$(mktemp -d)}
mkdir -p "$OUT"

# 1. A recording at rest: the actuator held at one length and one pressure for ~10 minutes.
if [ -z "$REST" ]; then
    REST="$OUT/rest.csv"
    "$PTCA" sim dataset rest --rate-hz 50 --duration-s 600 -o "$REST" --quiet
fi

# 2. White noise, drift, EMI spikes -> a budget file with the simulator's LDC keys.
"$PTCA" noise "$REST" -o "$OUT/budget.json"

# 3. The paper's calibration sweeps and its Fig. 7 validation run, simulated with that budget.
"$PTCA" sim dataset isobaric --rate-hz 50 --ldc "$OUT/budget.json" -o "$OUT/iso.csv" --quiet
"$PTCA" sim dataset fig7 --seed 10 --ldc "$OUT/budget.json" -o "$OUT/fig7.csv" --quiet

# 4. Calibrate (with the per-level swing gain) and estimate; the branch check says whether the estimate
#    passed the peak of L(F) the right way.
"$PTCA" calibrate "$OUT/iso.csv" --swing-gain -o "$OUT/params.json" -q
"$PTCA" estimate "$OUT/fig7.csv" --params "$OUT/params.json" -o "$OUT/estimate.csv"

echo "outputs in $OUT"
