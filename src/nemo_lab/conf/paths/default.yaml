# Where things go. root_dir: a source checkout's root (or the cwd of an installed package), or
# $NEMO_LAB_ROOT; generated datasets and flow caches: $NEMO_LAB_CACHE or ~/.cache/nemo_lab.
root_dir: ${nemo_lab.env:NEMO_LAB_ROOT,${nemo_lab.root:}}
log_dir: ${paths.root_dir}/outputs
cache_dir: ${nemo_lab.env:NEMO_LAB_CACHE,${oc.env:HOME}/.cache/nemo_lab}
output_dir: null
# A multirun's shared stages (run/stage_cache.py); null: the sweep's own SWEEP_DIR/stages/.
# `make tables` points Tables I and II at one folder, so Table II loads Table I's ego stages.
stage_dir: null
