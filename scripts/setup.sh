#!/usr/bin/env bash
# Installs everything causil needs on a fresh Debian 12 machine: MuJoCo 2.2, libclang for
# bindgen, libtorch 1.13 with the OpenMP OpenBLAS, mimalloc (the process's malloc: libtorch
# allocates and frees its tensors every step), a font for the plots, Debian's python3-torch
# (the same libtorch from Python: `bench train --peer` runs the paper's loops on it), and the Python
# readers the interoperability tests use, with Gymnasium's MuJoCo envs and Minari
# (recording from Python and the exporters are tested on them). Idempotent; run as root
# or with sudo available.
set -euo pipefail
packages=(libmujoco-dev libclang1-14 libclang-common-14-dev libtorch-dev libopenblas0-openmp libmimalloc-dev fonts-dejavu-core python3-torch)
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
