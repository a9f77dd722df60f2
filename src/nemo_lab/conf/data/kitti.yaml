# KITTI tracking (labels + OXTS poses as the IMU source + ORB-SLAM3 poses as the ORB source).
# No video here, so the box stream runs without its flow encoder.
source: kitti
root: ${oc.env:NEMO_LAB_KITTI,../shared/data/kitti_tracking}
cache_dir: ${paths.cache_dir}
sequences:
  train: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13]
  val: [14, 15, 16, 17]
  test: null   # null: test on the validation sequences
kitti:
  classes: [Car, Van, Truck]
  smoothing_frames: 1      # centred moving average of speed and yaw rate over N frames (1 = off)
  orb_unit_translation: true  # monocular-style ORB prior (HEV-I's ORB-SLAM2 was up to scale)
