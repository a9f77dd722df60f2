# HEV-I in the public FOL code's layout, plus per-video IMU CSVs:
#   <root>/<video>/tracks/*.pkl  (frame_id, bbox normalised cx cy w h, flow, ego_motion)
#   <root>/<video>/imu.csv       frame_id,speed_mps,yaw_rate_rps
source: hevi
root: ???
cache_dir: ${paths.cache_dir}
hevi:
  image_width: 1280
  image_height: 640
  dt: 0.1
