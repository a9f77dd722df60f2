# Table I's Const-Vel: repeat the last observed speed and yaw rate over the horizon.
defaults:
  - _self_
  - odometry: imu
stream: const_vel
net:
  _target_: nemo_lab.models.baselines.ConstVelEgo
  t_pred: ${data.t_pred}
task:
  _target_: nemo_lab.lit.ego_task.EgoTask
