# KITTI tracking, either the official download ([training/]label_02, oxts, calib, image_02: the
# box stream gets OpenCV flow when the images are there) or derived pose files (label_02,
# poses_oxts, poses_orbslam3; no images, no flow). Default root: $NEMO_LAB_KITTI or the
# shared/data/kitti_tracking beside the checkout. Split: sequence-level folds over the sequences
# that are not development ones (see data.folds), or give data.sequences.{train,val,test}.
source: kitti
root: ${nemo_lab.env:NEMO_LAB_KITTI,${paths.root_dir}/../shared/data/kitti_tracking}
cache_dir: ${paths.cache_dir}
batch_size: 128
train_batches: windows  # windows | scenes (whole scenes a batch: the joint stage decodes the
                        # ego stream once per frame; experiments/README.md)
mirror: 0.0             # the probability that a training scene is seen left-right mirrored in
                        # an epoch (augmentation: boxes, flow, turns reflected; data/mirror.py)
box_stride: 1
folds:
  count: 4
  index: 0          # 0 .. 3, or dev: the development split (where every default is chosen)
  # The development sequences (fixed before any run; ~20 % of the box and of the ego windows):
  # never a test or validation sequence of a fold, in every fold's training split.
  dev: [2, 5, 6, 10, 14]
kitti:
  layout: auto
  classes: [Car, Van, Truck]
  smoothing_frames: 1         # centred moving average of speed and yaw rate over N frames (1 = off;
                              # N > 1 lets a window's past average N // 2 frames of its future)
  orb_unit_translation: true  # monocular-style ORB prior (HEV-I's ORB-SLAM2 was up to scale)
  image_size: [1242, 375]
  dt: 0.1
