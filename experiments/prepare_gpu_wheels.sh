#!/usr/bin/env bash
# Downloads the wheels the GPU machine lacks (Python 3.12 there, jax/flax/optax/orbax/chex/scipy
# preinstalled; no MuJoCo) into .whl/, about 21 MB. On the GPU machine:
#   python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
#   export PYTHONPATH=/tmp/site:$PWD
# The maze experiment needs none of them; the MJX worlds need mujoco, mujoco-core, mujoco-mjx.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p .whl
for pkg in mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0 glfw==2.11.0 pyopengl==3.1.10 \
  trimesh==5.2.4 brax==0.14.2 jaxopt==0.8.5; do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform any \
    -d .whl "$pkg"
done
du -sh .whl
