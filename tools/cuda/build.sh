#!/usr/bin/env bash
# Builds the policy binaries with the `cuda` feature on a machine without a GPU, checks what they
# link against, and gathers them (stripped) with what the GPU run needs into one folder that is
# carried to a GPU machine and run there by tools/cuda/run-on-gpu.sh (README.md beside this file).
#
#   tools/cuda/build.sh [--out DIR]
#
# Environment:
#   STATION_CUDA_CACHE  where the CUDA wheels' venv and the link stubs go (default
#                       ${XDG_CACHE_HOME:-$HOME/.cache}/station-cuda); never inside the repository
#   CARGO_TARGET_DIR    as for cargo; the CUDA build uses its own subfolder `cuda/` of it (default
#                       target/cuda), so CPU builds in the same target dir are not invalidated
#   GPU_CARRY_MAX_MIB   largest allowed size of the output folder (default 64)
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out_dir="$repo_root/target/gpu-carry"
while [ $# -gt 0 ]; do
    case "$1" in
        --out) out_dir="$(realpath -m "${2:?--out needs a folder}")"; shift 2 ;;
        -h|--help) sed -n '2,14p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "build.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done

cache="${STATION_CUDA_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/station-cuda}"
target_dir="${CARGO_TARGET_DIR:-$repo_root/target}/cuda"
max_mib="${GPU_CARRY_MAX_MIB:-64}"
case "$cache/" in
    "$repo_root"/*) echo "build.sh: STATION_CUDA_CACHE ($cache) must be outside the repository" >&2; exit 2 ;;
esac

die() { echo "build.sh: $*" >&2; exit 1; }
for cmd in python3 cargo cc readelf strip ldd xz; do
    command -v "$cmd" >/dev/null 2>&1 || die "$cmd not found (tools/setup.sh installs the build tools)"
done

# CUDA 13.0 exactly: the GPU machines run a 13.0 driver, which may refuse PTX from a newer nvcc.
# Every wheel is pinned (installed without dependencies): nvcc otherwise pulls in nvidia-nvvm and
# nvidia-cuda-crt at their newest, whose PTX (ISA 9.5) the 13.0 ptxas refuses. curand numbers its
# releases 10.x (10.4.0 is CUDA 13.0's); cublas 13.0.2 is the one of CUDA 13.0 update 1, as nvcc
# 13.0.88 is.
cuda_wheels=(
    nvidia-cuda-nvcc==13.0.88
    nvidia-nvvm==13.0.88
    nvidia-cuda-crt==13.0.88
    nvidia-cuda-cccl==13.0.85
    nvidia-cuda-runtime==13.0.88
    nvidia-cuda-nvrtc==13.0.88
    nvidia-cublas==13.0.2.14
    nvidia-curand==10.4.0.35
)
# The PyTorch side of policy-bench needs diffusers (its DDIM scheduler); a PyTorch env may lack
# it and the GPU machine has no network, so its wheel (pure Python) is carried. 0.36 is the first
# that accepts huggingface_hub 1.x, which transformers 5 needs.
diffusers_wheel=diffusers==0.36.0
# What the binaries may NEED: the CUDA libraries the GPU machine provides (its driver's libcuda,
# its PyTorch env's cublas/curand/cudart), and the C/C++ runtime.
expected_cuda_needed="libcublas.so.13 libcuda.so.1 libcudart.so.13 libcurand.so.10"
system_needed_re='^(libc|libm|libgcc_s|libstdc\+\+|libpthread|libdl|librt|ld-linux-x86-64)\.so'

start_s=$SECONDS
step() { echo "build.sh: [$((SECONDS - start_s)) s] $*"; }

# --- 1. the pinned CUDA wheels in a venv of their own ---------------------------------------
venv="$cache/venv-cuda-13.0.88"
pins_file="$venv/.station-pins"
if [ ! -f "$pins_file" ] || [ "$(cat "$pins_file")" != "${cuda_wheels[*]}" ]; then
    step "installing ${cuda_wheels[*]} into $venv"
    rm -rf "$venv"
    python3 -m venv "$venv"
    nice -n 19 "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps \
        "${cuda_wheels[@]}" || die "pip could not install the CUDA wheels"
    echo "${cuda_wheels[*]}" >"$pins_file"
else
    step "CUDA wheels already in $venv"
fi
cu13="$("$venv/bin/python" -c 'import nvidia, os; print(os.path.join(list(nvidia.__path__)[0], "cu13"))')"
[ -x "$cu13/bin/nvcc" ] || die "no nvcc at $cu13/bin/nvcc after installing the wheels"
nvcc_release="$("$cu13/bin/nvcc" --version | sed -n 's/.*release \([0-9.]*\),.*/\1/p')"
[ "$nvcc_release" = "13.0" ] || die "nvcc at $cu13/bin reports release '$nvcc_release', expected 13.0"
for lib in libcublas.so.13 libcublasLt.so.13 libcurand.so.10 libnvrtc.so.13 libcudart.so.13; do
    [ -f "$cu13/lib/$lib" ] || die "$lib missing from $cu13/lib (a wheel's layout changed?)"
done

# --- 2. link stubs: lib*.so names and a libcuda.so without a driver --------------------------
# candle forces cudarc's dynamic-linking: the linker needs libcuda.so (the driver's, absent here)
# and unversioned names of the toolkit libraries. The stub libcuda has the driver's soname, so the
# binaries NEED libcuda.so.1 and get the real driver's at run time; it defines one empty function
# per `fn cu*` that this cudarc declares (its driver bindings, read from the locked version's
# source, so the list follows any cudarc update). Each returns CUDA_ERROR_NO_DEVICE (100): where
# the stub itself is loaded (the no-GPU check of run-on-gpu.sh --check-here), the binaries then
# see what a driver on a machine without a GPU reports.
link_dir="$cache/link"
mkdir -p "$link_dir"
step "reading the locked cudarc's driver bindings"
cudarc_sys="$(cd "$repo_root" && nice -n 19 cargo metadata --locked --format-version 1 --features policy-model/cuda | python3 -c '
import json, os, sys
pkgs = [p for p in json.load(sys.stdin)["packages"] if p["name"] == "cudarc"]
if len(pkgs) != 1:
    sys.exit(f"build.sh: expected one cudarc in the cuda build of Cargo.lock, found {len(pkgs)}")
print(os.path.join(os.path.dirname(pkgs[0]["manifest_path"]), "src/driver/sys/mod.rs"))
')"
[ -f "$cudarc_sys" ] || die "cudarc driver bindings not found at $cudarc_sys"
grep -oE '^[[:space:]]+fn cu[A-Za-z0-9_]+\(' "$cudarc_sys" | sed -E 's/^[[:space:]]+fn (cu[A-Za-z0-9_]+)\(/\1/' \
    | sort -u >"$link_dir/cuda-symbols.txt"
n_syms="$(wc -l <"$link_dir/cuda-symbols.txt")"
# cudarc 0.19 declares about 500; far fewer means the bindings' layout changed.
[ "$n_syms" -ge 100 ] || die "only $n_syms cu* functions found in $cudarc_sys"
sed -E 's/.*/int &(void) { return 100; }/' "$link_dir/cuda-symbols.txt" >"$link_dir/libcuda-stub.c"
cc -shared -fPIC -Wl,-soname,libcuda.so.1 -o "$link_dir/libcuda.so" "$link_dir/libcuda-stub.c"
step "stub libcuda.so: $n_syms functions from $(basename "$(dirname "$(dirname "$(dirname "$(dirname "$cudarc_sys")")")")")"
ln -sfn "$cu13/lib/libcublas.so.13" "$link_dir/libcublas.so"
ln -sfn "$cu13/lib/libcublasLt.so.13" "$link_dir/libcublasLt.so"
ln -sfn "$cu13/lib/libcurand.so.10" "$link_dir/libcurand.so"
ln -sfn "$cu13/lib/libnvrtc.so.13" "$link_dir/libnvrtc.so"
ln -sfn "$cu13/lib/libcudart.so.13" "$link_dir/libcudart.so"

# --- 3. which binaries, from which package ------------------------------------------------------
# policy-bench, policy-checkpoint and the policy server always; `train` and `train-bench` when a
# package has them (the trainer's binaries may not exist yet). Each package must have a `cuda`
# feature, or its binary would silently be a CPU-only build.
plan_txt="$(cd "$repo_root" && cargo metadata --locked --no-deps --format-version 1 | python3 -c '
import json, sys
required = ["policy-bench", "policy-checkpoint", "policy"]
optional = ["train", "train-bench"]
where = {}
for p in json.load(sys.stdin)["packages"]:
    for t in p["targets"]:
        if "bin" in t["kind"]:
            where[t["name"]] = p
for name in required + optional:
    p = where.get(name)
    if p is None:
        if name in required:
            sys.exit("build.sh: no package has a binary %s" % name)
        print("skip %s" % name)
        continue
    if "cuda" not in p["features"]:
        sys.exit("build.sh: package %s (binary %s) has no cuda feature" % (p["name"], name))
    print("build %s %s" % (name, p["name"]))
')" || die "could not work out which binaries to build"
mapfile -t plan <<<"$plan_txt"
bins=()
cargo_args=()
features=()
for line in "${plan[@]}"; do
    read -r what bin pkg <<<"$line"
    if [ "$what" = skip ]; then
        step "no binary $bin in the workspace yet: not built"
        continue
    fi
    bins+=("$bin")
    cargo_args+=(-p "$pkg" --bin "$bin")
    features+=("$pkg/cuda")
done

# --- 4. the build ----------------------------------------------------------------------------
export PATH="$cu13/bin:$PATH"
export CUDA_ROOT="$cu13"
# No GPU to probe here: the GPU machines are H100/H200 (sm_90).
export CUDA_COMPUTE_CAP=90
export CARGO_INCREMENTAL=0
# candle's kernel builder (cudaforge) runs nvcc on half the cores by default; its gguf/MoE
# kernels (compiled to machine code, several minutes each) dominate a cold build.
export CUDAFORGE_THREADS="${CUDAFORGE_THREADS:-$(nproc)}"
export CARGO_TARGET_DIR="$target_dir"
export RUSTFLAGS="${RUSTFLAGS:-} -L native=$link_dir"
features_csv="$(IFS=,; echo "${features[*]}")"
step "cargo build --release --locked --features $features_csv (${bins[*]}) into $target_dir"
build_start=$SECONDS
(cd "$repo_root" && nice -n 19 cargo build --release --locked --features "$features_csv" "${cargo_args[@]}") \
    || die "cargo build failed"
step "cargo build took $((SECONDS - build_start)) s"

# --- 5. check what each binary links against --------------------------------------------------
check_binary() {
    local bin="$1" needed cuda_needed other
    needed="$(readelf -d "$bin" | sed -n 's/.*(NEEDED).*Shared library: \[\(.*\)\]/\1/p' | sort)"
    cuda_needed="$(grep -vE "$system_needed_re" <<<"$needed" | tr '\n' ' ' | sed 's/ $//')"
    [ "$cuda_needed" = "$expected_cuda_needed" ] \
        || die "$bin NEEDS '$cuda_needed', expected exactly '$expected_cuda_needed'"
    if readelf -d "$bin" | grep -qE '\((RPATH|RUNPATH)\)'; then
        die "$bin has an RPATH/RUNPATH: $(readelf -d "$bin" | grep -E '\((RPATH|RUNPATH)\)')"
    fi
    # ldd resolves with this machine's paths: nothing may come from the stubs or the wheels.
    if ldd "$bin" | grep -F -e "$cache" -e "$repo_root"; then
        die "$bin resolves libraries from the build machine's scratch folders (above)"
    fi
    other="$(grep -E "$system_needed_re" <<<"$needed" | tr '\n' ' ')"
    echo "build.sh:   $(basename "$bin"): NEEDS $cuda_needed + $other"
}
step "checking the binaries' dynamic dependencies"
for b in "${bins[@]}"; do
    check_binary "$target_dir/release/$b"
done

# --- 6. the carried folder --------------------------------------------------------------------
# Each binary holds all of candle's CUDA kernels (PTX and sm_90a code): stripped, each is about
# 50 MB, three far over the 64 MiB a call carries; xz-compressed about 6 MB (run-on-gpu.sh unpacks
# them with Python's lzma, which every CPython has).
step "gathering the carried folder in $out_dir"
rm -rf "$out_dir"
mkdir -p "$out_dir/bin" "$out_dir/wheels"
stage="$(mktemp -d)"
trap 'rm -rf "$stage"' EXIT
for b in "${bins[@]}"; do
    strip -o "$stage/$b" "$target_dir/release/$b"
    nice -n 19 xz -T0 -6 -c "$stage/$b" >"$out_dir/bin/$b.xz"
    echo "build.sh:   $b: $(du -b "$target_dir/release/$b" | cut -f1) bytes, stripped $(du -b "$stage/$b" | cut -f1), xz $(du -b "$out_dir/bin/$b.xz" | cut -f1)"
done
wheel_cache="$cache/wheels"
mkdir -p "$wheel_cache"
if ! compgen -G "$wheel_cache/diffusers-${diffusers_wheel#*==}-*.whl" >/dev/null; then
    nice -n 19 python3 -m pip download -q --disable-pip-version-check --no-deps --only-binary=:all: \
        -d "$wheel_cache" "$diffusers_wheel" || die "pip could not download $diffusers_wheel"
fi
cp "$wheel_cache"/diffusers-"${diffusers_wheel#*==}"-*.whl "$out_dir/wheels/"
# glibc versions the binaries ask for (the GPU machine's must be at least the newest of them).
glibc_max="$(for b in "${bins[@]}"; do readelf -V "$stage/$b"; done | grep -oE 'GLIBC_[0-9]+\.[0-9]+(\.[0-9]+)?' \
    | sort -uV | tail -1)"
{
    echo "commit $(git -C "$repo_root" rev-parse HEAD)$(git -C "$repo_root" diff --quiet HEAD -- . ':!target' || echo ' (with uncommitted changes)')"
    echo "built $(date -u +%Y-%m-%dT%H:%M:%SZ) with $(cargo --version), nvcc $nvcc_release, CUDA_COMPUTE_CAP=$CUDA_COMPUTE_CAP"
    echo "wheels ${cuda_wheels[*]}"
    echo "needs $expected_cuda_needed; newest glibc symbol $glibc_max"
    for b in "${bins[@]}"; do echo "bin $b"; done
} >"$out_dir/MANIFEST"
(cd "$out_dir" && ls -l bin wheels | sed 's/^/build.sh:   /')
size_b="$(du -sb "$out_dir" | cut -f1)"
tracked_b="$(git -C "$repo_root" ls-files -z | (cd "$repo_root" && xargs -0 du -cb 2>/dev/null) | tail -1 | cut -f1)"
size_mib="$(python3 -c "print(f'{$size_b / 2**20:.1f}')")"
step "carried folder $out_dir: $size_mib MiB (the repository's tracked files: $(python3 -c "print(f'{$tracked_b / 2**20:.1f}')") MiB)"
[ "$size_b" -le $((max_mib * 1024 * 1024)) ] || die "$out_dir is $size_mib MiB, over the $max_mib MiB that can be carried"

# --- 7. the no-GPU check ----------------------------------------------------------------------
# With the stub standing in for the driver (every call reports CUDA_ERROR_NO_DEVICE) and the
# wheels' libraries, the stripped binaries must start, policy-bench --device cuda must stop with
# a clear error instead of crashing, and run-on-gpu.sh --dry-run must accept the folder.
step "no-GPU check (the stub as the driver)"
ln -sfn libcuda.so "$link_dir/libcuda.so.1"
run_libs="$link_dir:$cu13/lib"
check_dir="$stage/check"
mkdir -p "$check_dir"
# "Starts" = prints its usage (the policy service prints it and exits 1, as for any bad command
# line); a loader error or a crash prints none.
for b in "${bins[@]}"; do
    if LD_LIBRARY_PATH="$run_libs" "$stage/$b" --help >"$check_dir/help.txt" 2>&1 || true
        grep -q '^Usage:' "$check_dir/help.txt"; then
        echo "build.sh:   $b --help: starts"
    else
        case "$b" in
            # Written separately: their command line may not know --help.
            train|train-bench) echo "build.sh:   warning: $b --help failed: $(tail -1 "$check_dir/help.txt")" ;;
            *) die "$b --help failed: $(cat "$check_dir/help.txt")" ;;
        esac
    fi
done
set +e
msg="$(LD_LIBRARY_PATH="$run_libs" TMPDIR="$check_dir" "$stage/policy-bench" --device cuda --no-torch \
    --models tiny --reps 1 --warmup 0 --out "$check_dir/bench" 2>&1)"
rc=$?
set -e
if [ "$rc" -ne 1 ] || ! grep -q 'cannot open CUDA device 0' <<<"$msg"; then
    die "policy-bench --device cuda without a GPU: expected exit status 1 and 'cannot open CUDA device 0', got $rc: $msg"
fi
echo "build.sh:   policy-bench --device cuda without a GPU (exit 1): $msg"
STATION_CUDA_LIB_DIRS="$run_libs" OUT="$check_dir/gpu-results" "$repo_root/tools/cuda/run-on-gpu.sh" \
    --dry-run --carry "$out_dir" >"$check_dir/dry-run.txt" 2>&1 \
    || die "run-on-gpu.sh --dry-run failed on $out_dir: $(cat "$check_dir/dry-run.txt")"
echo "build.sh:   run-on-gpu.sh --dry-run: $(tail -1 "$check_dir/dry-run.txt")"
step "done: run tools/cuda/run-on-gpu.sh on the GPU machine with ${out_dir#"$repo_root"/} carried"
