# The built-in synthetic egocentric world (src/nemo_lab/data/synthetic.py), generated on first
# use into paths.cache_dir, keyed by its settings. HEV-I-like size: ~230 videos, 1920x1200 px.
source: synthetic
cache_dir: ${paths.cache_dir}
split:
  val_fraction: 0.15
  test_fraction: 0.15
  seed: 0
synthetic:
  videos: 230
  seed: 0
