#!/usr/bin/env bash
# The GPU benchmarks of docs/gpu.md in one script, for a machine with an OpenCL GPU (a lent
# device has little time: this builds once and runs each benchmark once). Writes one JSON
# file per benchmark into OUT (default: ./gpu-bench) and prints them.
#
#   scripts/gpu_bench.sh [OUT]
#
# 1. the fluid step in f32 at 256³ against the device's copy-kernel roofline;
# 2. the same in f64 at 128³;
# 3. the φ = 0.4 suspension (400 capsules, 128³): coupled step against the bare step, by phase;
# 4. the paper's Ca = 1 single capsule (R = 8, 128³): coupled step and the wall time of its
#    20 t* (`run_hours` in the JSON);
# 5. and 6. the same two coupled steps on this machine's CPU cores, for the table beside them.
set -euo pipefail
out=${1:-gpu-bench}
mkdir -p "$out"
cargo build --release --features gpu
bin=target/release/capsflow
run() {
    local name=$1
    shift
    echo "== $name: capsflow $*"
    "$bin" "$@" --json | tee "$out/$name.json"
    echo
}
run fluid_f32_256 bench --device gpu --size 256 --precision f32 --steps 200
run fluid_f64_128 bench --device gpu --size 128 --precision f64 --steps 200
run phi04_gpu bench --config examples/suspension_phi04.toml --device gpu --steps 20
run capsule_ca1_gpu bench --config examples/single_capsule.toml --set capsule.capillary=1 \
    --device gpu --steps 500
run phi04_cpu bench --config examples/suspension_phi04.toml --steps 10
run capsule_ca1_cpu bench --config examples/single_capsule.toml --set capsule.capillary=1 \
    --steps 50
