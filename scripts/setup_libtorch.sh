#!/usr/bin/env bash
# scripts/setup_libtorch.sh [VENV_DIR] [min|py|tabpfn]
#
# libtorch for the optional `tch` cargo feature (make test-tch, the PFN trainer). The default
# build needs none of this. VENV_DIR defaults to $TFMS3_TORCH_VENV, else
# ~/.cache/tfms3/torch-venv: outside the checkout, so a fresh clone on the same machine reuses
# it (4.4 GB in tabpfn mode).
#
# Creates (or reuses) a Python venv at VENV_DIR holding libtorch 2.15.0 from the PyPI
# torch wheel (the only Linux x86_64 build on PyPI is the CUDA 13.2 one, "2.15.0+cu132"),
# as needed by tch 0.27 / torch-sys 0.27 (build.rs: TORCH_VERSION = "2.15.0").
# Prints the LIBTORCH directory (…/site-packages/torch) as the ONLY line on stdout;
# all diagnostics go to stderr. Idempotent: a stamp file records the installed spec.
#
# Modes (measured on Debian bookworm, 2 cores, PyPI at ~80 MB/s):
#   min    (default) libtorch for tch on CPU only. `import torch` does NOT work.
#          ~555 MB download, 1.4 GB venv, ~50 s.
#   py     + the CUDA libs that libtorch_cuda.so / libtorch_python.so are linked
#          against, so `import torch` works (CPU) and tch can be linked with
#          -Wl,--no-as-needed -ltorch (needed for CUDA on a GPU box).
#          ~2.4 GB download, 4.0 GB venv, ~1.5-2 min. (No triton/cusolver/cuda-bindings.)
#   tabpfn py + tabpfn==2.2.1 and its deps (pandas, scipy, scikit-learn<1.7, ...),
#          installed with --no-deps so pip does not pull the rest of torch's CUDA
#          stack. ~4.4 GB venv.
#
# Env: PYTHON (interpreter used to create the venv, default python3),
#      TCH_SETUP_MODE (default mode if $2 is not given).
#
# Cargo afterwards (see REPORT.md):
#   export LIBTORCH="$(setup_libtorch.sh /opt/torch-venv)" LIBTORCH_CXX11_ABI=1
set -euo pipefail

VENV=${1:-${TFMS3_TORCH_VENV:-$HOME/.cache/tfms3/torch-venv}}
MODE=${2:-${TCH_SETUP_MODE:-min}}
PY=${PYTHON:-python3}

log() { printf 'setup_libtorch: %s\n' "$*" >&2; }

# --- pinned package sets -------------------------------------------------------
# torch's own pure-python deps (needed by `import torch`; harmless for min).
PKGS=(
  torch==2.15.0
  typing_extensions==4.16.0 sympy==1.14.0 mpmath==1.3.0 filelock==4.6.1
  jinja2==3.1.6 MarkupSafe==3.0.4 networkx==3.6.1 fsspec==2026.9.0
  # libtorch_cpu.so is DT_NEEDED on libcudart.so.13 + libcupti.so.13, even on CPU.
  # They land in site-packages/nvidia/cu13/lib, which is in libtorch's RUNPATH.
  nvidia-cuda-runtime==13.2.86 nvidia-cuda-cupti==13.2.86
)
if [[ $MODE == py || $MODE == tabpfn ]]; then
  # Everything libtorch_cuda.so is DT_NEEDED on (pins = torch 2.15.0's metadata /
  # cuda-toolkit 13.2.2 extras).
  PKGS+=(
    nvidia-cudnn-cu13==9.26.0.51 nvidia-cublas==13.4.1.3 nvidia-cufft==12.2.0.57
    nvidia-cusparse==12.7.10.12 nvidia-nvjitlink==13.5.79 nvidia-cuda-nvrtc==13.2.86
    nvidia-cufile==1.17.1.22 nvidia-cusparselt-cu13==0.8.1 nvidia-nccl-cu13==2.30.7
    nvidia-nvshmem-cu13==3.7.2
  )
fi
if [[ $MODE == tabpfn ]]; then
  PKGS+=(
    tabpfn==2.2.1 tabpfn-common-utils==0.2.23 einops==0.8.2 eval_type_backport==0.4.0
    huggingface_hub==0.36.2 hf-xet==1.8.2 joblib==1.6.0 pandas==2.3.3 numpy==2.4.6
    scipy==1.17.1 scikit-learn==1.6.1 threadpoolctl==3.8.0 pydantic==2.14.4
    pydantic_core==2.50.5 pydantic-settings==2.16.4 annotated-types==0.8.0
    typing-inspection==0.4.5 python-dotenv==1.2.4 cloudpickle==3.1.3 nvidia-ml-py==13.620.70
    packaging==26.4 platformdirs==4.15.1 posthog==8.17.6 python-dateutil==4.0.0 six==1.17.0
    pytz==2026.6 tzdata==2026.6 PyYAML==6.0.5 requests==2.34.2 urllib3==2.8.1 idna==3.22
    certifi==2026.10.19.post1 charset-normalizer==3.5.3 distro==1.9.0 tqdm==4.70.2
  )
fi
case $MODE in min|py|tabpfn) ;; *) log "unknown mode '$MODE' (min|py|tabpfn)"; exit 2;; esac

SPEC="mode=$MODE $(printf '%s\n' "${PKGS[@]}" | sha256sum | cut -c1-16)"
STAMP="$VENV/.setup_libtorch.stamp"

torch_dir() {
  # Avoid `import torch` (fails in min mode): locate site-packages via sysconfig.
  "$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"] + "/torch")'
}

if [[ -f $STAMP && $(cat "$STAMP") == "$SPEC" && -x $VENV/bin/python ]]; then
  T=$(torch_dir)
  if [[ -f $T/lib/libtorch_cpu.so ]]; then
    log "up to date ($SPEC)"
    echo "$T"
    exit 0
  fi
fi

if [[ ! -x $VENV/bin/python ]]; then
  log "creating venv $VENV with $PY"
  "$PY" -m venv "$VENV"
fi

log "installing ${#PKGS[@]} pinned packages (mode=$MODE)"
PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1 PIP_NO_WARN_SCRIPT_LOCATION=1 \
  "$VENV/bin/python" -m pip install -q --no-deps --only-binary=:all: --root-user-action=ignore \
  "${PKGS[@]}" >&2

T=$(torch_dir)
# --- verification --------------------------------------------------------------
if missing=$(LD_LIBRARY_PATH= ldd "$T/lib/libtorch_cpu.so" | grep 'not found'); then
  log "libtorch_cpu.so has unresolved libraries:"; log "$missing"; exit 1
fi
if [[ $MODE != min ]]; then
  if missing=$(LD_LIBRARY_PATH= ldd "$T/lib/libtorch_cuda.so" | grep 'not found'); then
    log "libtorch_cuda.so has unresolved libraries:"; log "$missing"; exit 1
  fi
  "$VENV/bin/python" -W ignore -c 'import torch; assert torch.__version__.startswith("2.15.0"), torch.__version__' >&2
fi
if [[ $MODE == tabpfn ]]; then
  TABPFN_DISABLE_TELEMETRY=1 "$VENV/bin/python" -W ignore -c 'import tabpfn; from tabpfn import TabPFNClassifier, TabPFNRegressor' >&2
fi

echo "$SPEC" > "$STAMP"
log "ok; for cargo: export LIBTORCH=$T LIBTORCH_CXX11_ABI=1"
echo "$T"
