# Sourced by the device-machine scripts (gpu_train.sh, gpu_variants.sh) from the repo root: installs the carried
# wheels (.wheels/; that machine has no network), runs the package from the tree, and puts the grasp sets built on
# the workstation (cached under ~/.cache/gatac_jax/objects, carried in .devcache/) where the package looks for
# them: building those of the 500 training shapes takes minutes, which a 10-minute device call cannot spare.
for whl in .wheels/*.whl; do
  name=$(basename "$whl" | cut -d- -f1)
  python3 -m pip show -q "$name" >/dev/null 2>&1 || python3 -m pip install -q --no-deps "$whl" 2>&1 | tail -1
done
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}" GATAC_JAX_CACHE=/tmp/gatac_jax_cache
[ -d .devcache/objects ] && mkdir -p "$GATAC_JAX_CACHE" && cp -r .devcache/objects "$GATAC_JAX_CACHE/"
