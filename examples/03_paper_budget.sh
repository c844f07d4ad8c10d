#!/bin/sh
# The paper's Fig. 7 on the simulated sample whose reading makes the paper's own method score the paper's
# published figure (3.79 %): white noise 0.010 uH, no drift, the shipped EMI spikes, and no model-form error
# (--model-form 0). docs/observer.md, "The running report's late hysteresis", has the numbers over sixteen
# seeds (ptca 1.57 % force NRMSE on average, 16 of 16 without a wrong passage; the paper's method 4.34 %,
# "Which budgets reproduce the paper's own Fig. 7"); this runs seed 1 (about 10 s). Since 2026-12-15 the
# simulator's default budget is the neighbouring 0.009 uH of the same family (docs/sim.md, "The default budget"),
# so `ptca sim dataset` without --ldc and --model-form gives nearly the same; this file shows how a budget is set.
# Run from the repository root:  sh examples/03_paper_budget.sh [OUTDIR]
set -eu
PTCA=${PTCA:-ptca}
command -v "$PTCA" >/dev/null 2>&1 || PTCA=.venv/bin/ptca
OUT=${1:-$(mktemp -d)}
mkdir -p "$OUT"

# 1. The budget, in the file format ptca noise writes from a real rig's rest recording.
cat > "$OUT/budget.json" <<'JSON'
{"format": "ptca-ldc-budget", "version": 1,
 "ldc1614": {"noise_uh": 0.010, "drift_sigma_uh": 0.0, "drift_tau_s": 60.0, "spike_prob": 0.0002, "spike_uh": 0.3}}
JSON

# 2. The paper's calibration sweeps and its Fig. 7 validation run on that sample.
"$PTCA" sim dataset isobaric --rate-hz 50 --seed 1 --ldc "$OUT/budget.json" --model-form 0 -o "$OUT/iso.csv" --quiet
"$PTCA" sim dataset fig7 --seed 11 --ldc "$OUT/budget.json" --model-form 0 -o "$OUT/fig7.csv" --quiet

# 3. Calibrate and estimate with the defaults: the printed force NRMSE and branch check are the issue's
#    Fig. 7 targets (force <= 2 %, length <= 5 %, no wrong passage).
"$PTCA" calibrate "$OUT/iso.csv" -o "$OUT/params.json" -q
"$PTCA" estimate "$OUT/fig7.csv" --params "$OUT/params.json" -o "$OUT/estimate.csv"

echo "outputs in $OUT"
