# A dataset folder in our layout (docs/DATA_LAYOUT.md), written by `nemo-lab data synthetic`,
# `nemo-lab data kitti`, `nemo-lab data from-video` or by hand: data=folder data.root=DIR
source: folder
root: ???
cache_dir: ${paths.cache_dir}
