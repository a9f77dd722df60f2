# Table II's Const-Vel: move the centre by its last observed step; scaling: also width and height.
stream: const_vel
net:
  _target_: nemo_lab.models.baselines.ConstVelBox
  t_pred: ${data.t_pred}
  scaling: false
task:
  _target_: nemo_lab.lit.box_task.BoxTask
