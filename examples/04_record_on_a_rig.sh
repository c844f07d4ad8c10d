#!/bin/sh
# A first day on a rig, rehearsed on a simulated one: 'ptca record' runs the paper's protocols over the rig's
# serial port, and the recordings go through calibrate, noise and estimate.  On a real rig skip step 1 and
# give --port /dev/ttyACM0 (docs/calibration.md, section 0; firmware/README.md for the wiring).  About 1 min.
# Run from the repository root:  sh examples/04_record_on_a_rig.sh [OUTDIR]
set -eu
PTCA=${PTCA:-ptca}
command -v "$PTCA" >/dev/null 2>&1 || PTCA=.venv/bin/ptca
OUT=${1:-$(mktemp -d)}
mkdir -p "$OUT"

# 1. A simulated rig with a stage, a load cell and the LDC on a pseudo-terminal, 20x faster than real time
#    (ptca record waits in the rig's time, so the protocols run 20x faster too).
cat > "$OUT/rig.toml" <<'TOML'
speed = 20.0
[[rig]]
id = "s1"
fixture = "isobaric"
x0_mm = 100.0
length_mm = 100.0
sensors = ["ldc", "loadcell", "pressure"]
seed = 5
sample_rate_hz = 200
TOML
"$PTCA" sim rig "$OUT/rig.toml" > "$OUT/rig.out" &
RIG=$!
trap 'kill $RIG 2>/dev/null || true' EXIT INT TERM
PORT=""
for _ in $(seq 200); do  # up to 20 s for the rig's "s1 /dev/pts/N" line
  PORT=$(awk '/^s1 /{print $2}' "$OUT/rig.out")
  [ -n "$PORT" ] && break
  sleep 0.1
done
[ -n "$PORT" ] || { echo "the simulated rig did not start"; exit 1; }

# 2. Record: the calibration sweeps (one cycle per level here; the paper's three are the default), two minutes
#    at rest, the Fig. 7 validation run.
"$PTCA" record isobaric --port "$PORT" --x0-mm 100 --cycles 1 -o "$OUT/iso.csv" -q
"$PTCA" record rest --port "$PORT" -o "$OUT/rest.csv" -q
"$PTCA" record fig7 --port "$PORT" --x0-mm 100 -o "$OUT/fig7.csv" -q

# 3. Calibrate, measure the reading's error budget, estimate the validation run against the load cell.
"$PTCA" calibrate "$OUT/iso.csv" -o "$OUT/params.json" -q
"$PTCA" noise "$OUT/rest.csv" -o "$OUT/budget.json"
"$PTCA" estimate "$OUT/fig7.csv" --params "$OUT/params.json" -o "$OUT/estimate.csv"

echo "outputs in $OUT"
