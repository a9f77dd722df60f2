# Ridge regression from the past speed and yaw rate (relative to the last) to the future ones,
# its penalty chosen on the validation split (nemo_lab.models.fitted.RidgeEgo). Not in the paper.
defaults:
  - _self_
  - odometry: imu
stream: ridge
net:
  _target_: nemo_lab.models.fitted.RidgeEgo
  t_obs: ${data.t_obs}
  t_pred: ${data.t_pred}
  dim: ${ego.odometry.dim}
task:
  _target_: nemo_lab.lit.ego_task.EgoTask
