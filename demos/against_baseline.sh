#!/usr/bin/env bash
# The cube at N cells a side, 25 h, timed against an older commit's code in one session, one
# run after the other (docs/benchmarks.md, "Against the code of 39e3899"):
#   git worktree add /tmp/base 39e3899
#   demos/against_baseline.sh /tmp/base 32 [OUT]
# Runs the old code's default cube (local radius 1 then), then today's with radius 1: Jacobi,
# Jacobi + f32 storage, multigrid, multigrid + f32 storage, the additive multigrid cycle, and
# that with break rounds relaxed by a tenth (additive_loose: solver.break_reduction = 0.1; and
# additive_loose_f32 with f32 storage; additive_loose_f32_entry with the tangent copied per
# adjacency entry too, solver.tangent_layout = "entry")
# (ROWS="multigrid additive" picks some of them). Prints wall seconds and the load average
# after each run. Run it on an otherwise idle machine.
set -euo pipefail
base=$(cd "${1:?usage: against_baseline.sh WORKTREE CELLS [OUT]}" && pwd)
cells=${2:?usage: against_baseline.sh WORKTREE CELLS [OUT]}
out=${3:-/tmp/against_baseline_$cells}
mkdir -p "$out"
out=$(cd "$out" && pwd)
here=$(cd "$(dirname "$0")/.." && pwd)
# the local policy at 0.25 h, as 39e3899's default (the cube's own default is sequential
# breaking at 0.1 h with multigrid since: scenes.SEQUENTIAL_SOLVER); scene PRECONDITIONER EXTRA NAME
scene() { echo "{\"scene\": \"cube\", \"solver.fracture\": \"local\", \"solver.local_radius\": 1, \"solver.drying_step_h\": 0.25, \"solver.preconditioner\": \"$1\"$2}" > "$out/$3.json"; }
scene jacobi "" jacobi
scene jacobi ", \"solver.tangent_precision\": \"f32\"" jacobi_f32
scene multigrid "" multigrid
scene multigrid ", \"solver.tangent_precision\": \"f32\"" multigrid_f32
scene multigrid ", \"solver.multigrid_cycle\": \"additive\"" additive
scene multigrid ", \"solver.multigrid_cycle\": \"additive\", \"solver.break_reduction\": 0.1" additive_loose
scene multigrid ", \"solver.multigrid_cycle\": \"additive\", \"solver.break_reduction\": 0.1, \"solver.tangent_precision\": \"f32\"" additive_loose_f32
scene multigrid ", \"solver.multigrid_cycle\": \"additive\", \"solver.break_reduction\": 0.1, \"solver.tangent_precision\": \"f32\", \"solver.tangent_layout\": \"entry\"" additive_loose_f32_entry
timed() {
    local label=$1; shift
    local t0 t1
    t0=$(date +%s.%N)
    "$@" > "$out/$label.log" 2>&1
    t1=$(date +%s.%N)
    printf '%-14s %8.1f s  load %s  %s\n' "$label" "$(echo "$t1 - $t0" | bc)" \
        "$(cut -d' ' -f1-3 /proc/loadavg)" "$(grep '^done' "$out/$label.log")"
}
rm -rf "$out/baseline"
timed baseline env -C "$base" PYTHONPATH="$base" python -m tacrack.demo cube --cells "$cells" \
    --no-render --out "$out/baseline"
for s in ${ROWS:-jacobi jacobi_f32 multigrid multigrid_f32 additive additive_loose additive_loose_f32 additive_loose_f32_entry}; do
    timed "$s" env -C "$here" python -m tacrack.demo "$out/$s.json" --cells "$cells" --no-render \
        --out "$out/$s" --overwrite
done
