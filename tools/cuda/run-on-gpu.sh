#!/usr/bin/env bash
# Runs the GPU benchmarks on an NVIDIA GPU machine from binaries built beforehand by
# tools/cuda/build.sh (that machine needs no Rust toolchain and no network): the candle policy
# against the PyTorch reference, both on the GPU, and the training benchmark when it was built.
# Run from a copy of the repository with the carried folder in place (README.md beside this file).
#
#   tools/cuda/run-on-gpu.sh [--carry DIR] [--dry-run]
#
#   --carry DIR  the folder build.sh wrote (default target/gpu-carry)
#   --dry-run    check the layout, the libraries and the Python side, run nothing on the GPU
#
# Environment:
#   OUT                    where the results go (default target/gpu-results)
#   PYTHON                 the interpreter with PyTorch (CUDA build) and its CUDA 13 libraries
#                          (default python3)
#   STATION_CUDA_LIB_DIRS  extra folders (colon-separated) searched first for the libraries
#   POLICY_BENCH_ARGS      extra arguments to policy-bench (default: --reps 10 --warmup 3)
#   TRAIN_BENCH_ARGS       extra arguments to train-bench
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$repo_root"
carry="target/gpu-carry"
dry_run=0
while [ $# -gt 0 ]; do
    case "$1" in
        --carry) carry="${2:?--carry needs a folder}"; shift 2 ;;
        --dry-run) dry_run=1; shift ;;
        -h|--help) sed -n '2,18p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "run-on-gpu.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
carry="$(realpath -m "$carry")"
out="$(realpath -m "${OUT:-target/gpu-results}")"
python="${PYTHON:-python3}"
mkdir -p "$out"
log="$out/run-on-gpu.log"
# Everything printed also goes to the log in $OUT.
exec > >(tee -a "$log") 2>&1

die() { echo "run-on-gpu.sh: FAILED: $*" >&2; exit 1; }
say() { echo "run-on-gpu.sh: $*"; }
start_s=$SECONDS

# --- 1. the carried folder --------------------------------------------------------------------
[ -f tools/policy-bench/torch_side.py ] || die "tools/policy-bench/torch_side.py missing: run from a copy of the repository"
[ -f "$carry/MANIFEST" ] || die "no $carry/MANIFEST: carry the folder tools/cuda/build.sh wrote (or pass --carry DIR)"
for b in policy-bench policy-checkpoint policy; do
    [ -f "$carry/bin/$b.xz" ] || die "$carry/bin/$b.xz missing (rebuild with tools/cuda/build.sh)"
done
compgen -G "$carry/wheels/diffusers-*.whl" >/dev/null || die "no diffusers wheel in $carry/wheels"
say "carried folder $carry ($(du -sh "$carry" | cut -f1)):"
sed 's/^/    /' "$carry/MANIFEST"
# The binaries travel xz-compressed; unpacked into a scratch folder with Python's lzma (no xz
# tool needed there).
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
bin="$work/bin"
mkdir -p "$bin"
for f in "$carry"/bin/*.xz; do
    b="$(basename "$f" .xz)"
    "$python" -c 'import lzma, shutil, sys
with lzma.open(sys.argv[1]) as src, open(sys.argv[2], "wb") as dst:
    shutil.copyfileobj(src, dst)' "$f" "$bin/$b" || die "could not unpack $f"
    chmod +x "$bin/$b"
done

# --- 2. the libraries the binaries NEED ---------------------------------------------------------
# libcuda.so.1 is the driver's; cublas (with cublasLt, which it loads), curand and cudart are the
# CUDA 13 libraries of the PyTorch env's nvidia wheels (nvidia/cu13/lib, or nvidia/<name>/lib in
# the older layout).
needed=(libcuda.so.1 libcublas.so.13 libcublasLt.so.13 libcurand.so.10 libcudart.so.13)
search=()
if [ -n "${STATION_CUDA_LIB_DIRS:-}" ]; then
    IFS=: read -r -a extra <<<"$STATION_CUDA_LIB_DIRS"
    search+=("${extra[@]}")
fi
if py_dirs="$("$python" - 2>/dev/null <<'PY'
import glob, os, site, sys
roots = []
try:
    import nvidia
    roots += list(nvidia.__path__)
except ImportError:
    pass
for sp in site.getsitepackages() + [site.getusersitepackages()]:
    roots.append(os.path.join(sp, "nvidia"))
seen = set()
for r in roots:
    for d in [os.path.join(r, "cu13", "lib")] + sorted(glob.glob(os.path.join(r, "*", "lib"))):
        d = os.path.realpath(d)
        if os.path.isdir(d) and d not in seen:
            seen.add(d)
            print(d)
PY
)"; then
    while IFS= read -r d; do
        [ -n "$d" ] && search+=("$d")
    done <<<"$py_dirs"
else
    say "warning: $python could not list its site-packages (is it the PyTorch env? set PYTHON)"
fi
# Where drivers put libcuda (containers mount it under /usr/local/nvidia).
search+=(/usr/local/nvidia/lib64 /usr/local/nvidia/lib /usr/lib/x86_64-linux-gnu /usr/lib64 /usr/lib /usr/local/cuda/lib64 /usr/lib/wsl/lib)
lib_dirs=()
missing=()
for lib in "${needed[@]}"; do
    found=""
    for d in "${search[@]}"; do
        if [ -n "$d" ] && [ -e "$d/$lib" ]; then found="$d"; break; fi
    done
    if [ -z "$found" ] && [ "$lib" = libcuda.so.1 ]; then
        found="$(ldconfig -p 2>/dev/null | sed -n 's/^[[:space:]]*libcuda\.so\.1 (.*x86-64.*) => \(.*\)$/\1/p' | head -1)"
        found="${found%/*}"
    fi
    if [ -z "$found" ]; then
        missing+=("$lib")
        continue
    fi
    say "  $lib: $found"
    case " ${lib_dirs[*]-} " in *" $found "*) ;; *) lib_dirs+=("$found") ;; esac
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "run-on-gpu.sh: FAILED: missing ${missing[*]}" >&2
    echo "  searched: ${search[*]} and ldconfig's cache" >&2
    echo "  libcuda.so.1 comes with the NVIDIA driver; the others with the PyTorch env's CUDA 13 wheels" >&2
    echo "  (nvidia-cublas, nvidia-curand, nvidia-cuda-runtime): set PYTHON to that env's interpreter," >&2
    echo "  or STATION_CUDA_LIB_DIRS to the folders that hold them" >&2
    exit 1
fi
LD_LIBRARY_PATH="$(IFS=:; echo "${lib_dirs[*]}")${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export LD_LIBRARY_PATH
for b in "$bin"/*; do
    if ldd "$b" | grep -q 'not found'; then
        ldd "$b" | grep 'not found' >&2
        die "$(basename "$b") cannot resolve the libraries above with LD_LIBRARY_PATH=$LD_LIBRARY_PATH"
    fi
done
# "Starts" = prints its usage (the policy service exits 1 after it); a loader error prints none.
for b in policy-bench policy-checkpoint policy; do
    { "$bin/$b" --help 2>&1 || true; } | grep -q '^Usage:' || die "$b --help printed no usage: the binary does not start here"
done
say "every carried binary resolves its libraries; policy-bench, policy-checkpoint and policy start"

# --- 3. the machine -----------------------------------------------------------------------------
{
    echo "== $(date -u +%Y-%m-%dT%H:%M:%SZ) $(uname -srm)"
    echo "== CPU: $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -1), $(nproc) cores"
    echo "== MANIFEST"; cat "$carry/MANIFEST"
    echo "== LD_LIBRARY_PATH=$LD_LIBRARY_PATH"
    echo "== nvidia-smi"
    nvidia-smi 2>&1 || echo "(nvidia-smi failed or is missing)"
} >"$out/machine.txt"
cat "$out/machine.txt"
gpu_ok=1
nvidia-smi -L >/dev/null 2>&1 || gpu_ok=0

# --- 4. the PyTorch side --------------------------------------------------------------------------
# The GPU machine has no network: diffusers (the reference's DDIM scheduler) comes from the
# carried wheel when the env lacks it, into a scratch folder on PYTHONPATH.
if ! "$python" -c 'import diffusers' >/dev/null 2>&1; then
    site_dir="$work/site"
    PIP_ROOT_USER_ACTION=ignore "$python" -m pip install -q --no-index --no-deps --no-compile --disable-pip-version-check \
        --target "$site_dir" "$carry"/wheels/diffusers-*.whl || die "could not install the carried diffusers wheel"
    export PYTHONPATH="$site_dir${PYTHONPATH:+:$PYTHONPATH}"
    say "diffusers from the carried wheel ($(basename "$carry"/wheels/diffusers-*.whl))"
fi
torch_check='try:
    import torch, transformers, diffusers, safetensors
except ImportError as e:
    raise SystemExit(f"cannot import {e.name}: {e}")
print(f"torch {torch.__version__} (CUDA {torch.version.cuda}), transformers {transformers.__version__}, diffusers {diffusers.__version__}")
if not torch.cuda.is_available():
    raise SystemExit("torch sees no CUDA device")
print(f"torch sees {torch.cuda.get_device_name(0)}")'
torch_ok=1
"$python" -c "$torch_check" || torch_ok=0

if [ "$dry_run" = 1 ]; then
    [ "$gpu_ok" = 1 ] || say "dry run: no GPU here (nvidia-smi -L failed); a real run stops at this point"
    [ "$torch_ok" = 1 ] || say "dry run: the PyTorch side is not ready with $python (above); a real run stops at this point"
    would="policy-bench --device cuda"
    [ -x "$bin/train-bench" ] && would+=" and train-bench --device cuda"
    say "dry run: layout and libraries OK; would run $would into $out"
    exit 0
fi
[ "$gpu_ok" = 1 ] || die "nvidia-smi sees no GPU"
[ "$torch_ok" = 1 ] || die "the PyTorch side is not ready with $python (above); set PYTHON to the env with CUDA PyTorch"

# --- 5. the benchmarks ----------------------------------------------------------------------------
status=0
# Inference: tiny and mimic-one, both sides on the GPU, in one run (a few minutes at most).
read -r -a pb_args <<<"${POLICY_BENCH_ARGS:---reps 10 --warmup 3}"
say "[$((SECONDS - start_s)) s] policy-bench --device cuda ${pb_args[*]}"
if timeout 420 "$bin/policy-bench" --device cuda --models tiny,mimic-one \
    --python "$(command -v "$python")" --torch-script tools/policy-bench/torch_side.py \
    --out "$out/policy-bench" "${pb_args[@]}" 2>&1 | tee "$out/policy-bench.log"; then
    say "policy-bench: results in $out/policy-bench (policy.md, policy.json)"
else
    say "policy-bench FAILED (see $out/policy-bench.log)"
    status=1
fi

# HOOK: the training benchmark. Its binary `train-bench` (written separately) is built by build.sh
# once a package has it; it is expected to take --device cuda. Extra arguments: TRAIN_BENCH_ARGS.
if [ -x "$bin/train-bench" ]; then
    read -r -a tb_args <<<"${TRAIN_BENCH_ARGS:-}"
    say "[$((SECONDS - start_s)) s] train-bench --device cuda ${tb_args[*]}"
    if (cd "$out" && timeout 300 "$bin/train-bench" --device cuda "${tb_args[@]}") 2>&1 \
        | tee "$out/train-bench.log"; then
        say "train-bench: done (log in $out/train-bench.log)"
    else
        say "train-bench FAILED (see $out/train-bench.log)"
        status=1
    fi
else
    say "no train-bench in $carry/bin: the training benchmark is skipped (build.sh builds it once it exists)"
fi

say "[$((SECONDS - start_s)) s] finished; everything is in $out"
exit $status
