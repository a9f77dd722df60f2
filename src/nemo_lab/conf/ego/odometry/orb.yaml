# ORB-style visual odometry: yaw change, unit translation x, z; 3 numbers a step.
source: orb
dim: 3
