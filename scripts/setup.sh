#!/usr/bin/env bash
# Installs everything causil needs on a fresh Debian 12 machine: MuJoCo 2.2, libclang for
# bindgen, libtorch 1.13 with the OpenMP OpenBLAS, mimalloc (the process's malloc: libtorch
# allocates and frees its tensors every step), a font for the plots, Debian's python3-torch
# (the same libtorch from Python: `bench train --peer` runs the paper's loops on it), and the Python
# readers the interoperability tests use, with Gymnasium's MuJoCo envs and Minari
# (recording from Python and the exporters are tested on them). Idempotent; run as root
# or with sudo available.
set -euo pipefail
packages=(libmujoco-dev libclang1-14 libclang-common-14-dev libtorch-dev libopenblas0-openmp libmimalloc-dev fonts-dejavu-core python3-torch python3-venv)
sudo=""
if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
python3 -c "import mcap, safetensors, numpy, gymnasium, mujoco, minari, h5py, tensorboard" 2>/dev/null \
  || python3 -m pip install -q mcap safetensors numpy "gymnasium[mujoco]==1.0.0" \
       "mujoco==3.2.7" "minari[hdf5]==0.5.3" "tensorboard==2.22.0"
# The peer of `expert bench --peer`: Stable-Baselines3's SAC on Debian's python3-torch (the
# libtorch causil links), in a virtual environment beside the system's packages. Debian's
# torch is 1.13.0a0, a pre-release to pip, so SB3 and its dependencies are installed
# without resolving (pinned, the versions that run on Debian 12's numpy 1.24).
peer="$(cd "$(dirname "$0")/.." && pwd)/.venv-peer"
if ! "$peer/bin/python" -c "import stable_baselines3, gymnasium, mujoco, torch" 2>/dev/null; then
  /usr/bin/python3 -m venv --system-site-packages "$peer"
  "$peer/bin/pip" install -q --no-deps stable-baselines3==2.4.1 gymnasium==1.0.0 \
    mujoco==3.2.7 cloudpickle==3.1.3 Farama-Notifications==0.0.6 typing_extensions==4.13.2 \
    glfw==2.11.1 absl-py==2.5.1 etils==1.15.0 PyOpenGL==4.0.0 imageio==2.38.2 \
    matplotlib==3.8.4 contourpy==1.2.1 cycler==0.12.1 fonttools==4.69.1 kiwisolver==1.5.1 \
    pillow==13.0.0 pyparsing==3.2.3 python-dateutil==2.9.0.post0 six==1.17.0 \
    pandas==2.2.3 pytz==2026.6 tzdata==2026.6 packaging==26.4
fi
