#!/usr/bin/env bash
# Two builds of the `train` binary, side by side on one dataset: alternating runs of N steps
# each (A, B, A, B, ...), each run's steps/s from the trainer's own timer, the CPU time the
# hypervisor stole during each run (a VM's stall is the machine's, not the code's), the p50 and
# max of each side and the ratio of the p50s. Both sides must end on the same loss: a speed-up
# that changes the training is a bug.
#
#   tools/train-bench/train-ab.sh OLD_TRAIN NEW_TRAIN DATASET POLICY_JSON [STEPS] [REPS]
set -euo pipefail
if [ $# -lt 4 ]; then
    sed -n '2,8p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
a=$1 b=$2 dataset=$3 policy=$4 steps=${5:-60} reps=${6:-4}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores," \
    "$(grep -o -w -m1 'avx512f' /proc/cpuinfo | head -1 || true) $(grep -o -w -m1 'avx2' /proc/cpuinfo | head -1 || true)," \
    "load $(cut -d' ' -f1-3 /proc/loadavg)"

steal() { awk '/^cpu /{print $9}' /proc/stat; }
ticks=$(getconf CLK_TCK)
declare -A rates
for rep in $(seq "$reps"); do
    for side in A B; do
        bin=$a; [ "$side" = B ] && bin=$b
        rm -rf "$work/$side"
        s0=$(steal)
        line=$("$bin" --dataset "$dataset" --out "$work/$side" --policy "$policy" \
            --steps 100000 --batch-size 32 --stop-after "$steps" \
            --save-every 1000000 --val-every 1000000 2>&1 | grep ' steps in ')
        s1=$(steal)
        secs=$(echo "$line" | sed -E 's/.* steps in ([0-9.]+) s.*/\1/')
        rate=$(echo "$steps / $secs" | bc -l)
        rates[$side]+="$rate "
        printf '%s run %d: %.3f steps/s (%s s), stolen %.1f s\n' "$side" "$rep" "$rate" "$secs" \
            "$(echo "($s1 - $s0) / $ticks" | bc -l)"
        tail -1 "$work/$side/log.jsonl" | sed -E 's/.*"loss":([0-9.e-]+).*/\1/' >"$work/$side.loss"
    done
done
p50() { tr ' ' '\n' | grep . | sort -g | awk '{v[NR]=$1} END {print v[int((NR+1)/2)]}'; }
max() { tr ' ' '\n' | grep . | sort -g | tail -1; }
pa=$(echo "${rates[A]}" | p50) pb=$(echo "${rates[B]}" | p50)
printf 'A p50 %.3f max %.3f steps/s; B p50 %.3f max %.3f steps/s; B/A %.2fx\n' \
    "$pa" "$(echo "${rates[A]}" | max)" "$pb" "$(echo "${rates[B]}" | max)" "$(echo "$pb / $pa" | bc -l)"
if cmp -s "$work/A.loss" "$work/B.loss"; then
    echo "same loss at step $steps: $(cat "$work/A.loss")"
else
    echo "the losses differ: A $(cat "$work/A.loss"), B $(cat "$work/B.loss")" >&2
    exit 1
fi
