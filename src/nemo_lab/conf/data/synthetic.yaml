# The built-in synthetic egocentric world (nemo_lab.data.synthetic), generated on first use into
# paths.cache_dir, keyed by its settings. HEV-I-like size: ~230 videos, 1920 x 1200 px.
# CPU sizing: batch 128 (paper: 32), box windows every 4th frame (paper: every frame).
source: synthetic
cache_dir: ${paths.cache_dir}
batch_size: 128
train_batches: windows  # windows | scenes (whole scenes a batch: the joint stage decodes the
                        # ego stream once per frame; experiments/README.md)
mirror: 0.0             # the probability that a training scene is seen left-right mirrored in
                        # an epoch (augmentation: boxes, flow, turns reflected; data/mirror.py);
                        # off: on validation (RNN-A, RNN-AE) 0.5 moved nothing (experiments/README.md)
box_stride: 4
split:
  val_fraction: 0.15
  test_fraction: 0.15
  seed: 0
  held_out: null  # a manoeuvre (left, right, straight, stop_and_go, slow_down): its videos
                  # are the test split, out of distribution; the rest train and validate
synthetic:
  videos: 230
  seed: 0
