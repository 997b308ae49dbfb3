#!/usr/bin/env bash
# Benchmarks of BENCHMARKS.md: criterion (time per estimator step, whole-log replay,
# simulator) and the Rust/NumPy speed ratio of the wenz2016 EKF on the same log.
# Usage: bash bench/run.sh   (from the repository root; needs python3 with numpy)
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -c "import numpy" 2>/dev/null || python3 -m pip install --quiet numpy
out=$(mktemp -d)
cargo build --release -p onboard -p airdata --example replay_timing
./target/release/onboard sim --scenario wenz2016 --seed 1 --out "$out/wenz2016.csv" --quiet
rust=$(./target/release/examples/replay_timing "$out/wenz2016.csv")
py=$(python3 bench/wenz2016_reference.py "$out/wenz2016.csv")
echo "rust:  $rust"
echo "numpy: $py"
python3 - "$rust" "$py" <<'PY'
import json, sys
r, p = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"wenz2016 on the same {r['rows']}-row log: Rust {r['us_per_step']:.3f} us/step, "
      f"NumPy {p['us_per_step']:.1f} us/step, ratio {p['us_per_step'] / r['us_per_step']:.0f}x")
PY
cargo bench -p airdata --bench estimators 2>&1 | grep -E "^[a-z_0-9]+/|time:|thrpt:"
rm -rf "$out"
