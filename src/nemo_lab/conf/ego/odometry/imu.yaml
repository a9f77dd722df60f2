# IMU odometry: speed (m/s) and yaw rate (rad/s), 2 numbers a step.
source: imu
dim: 2
