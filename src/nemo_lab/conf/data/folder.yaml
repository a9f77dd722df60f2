# A dataset folder in our layout (docs/DATA_LAYOUT.md): written by nemo_lab.data.synthetic.world,
# nemo_lab.data.sources.kitti --out, or by hand. Usage: data=folder data.root=/path/to/dataset
source: folder
root: ???
cache_dir: ${paths.cache_dir}
