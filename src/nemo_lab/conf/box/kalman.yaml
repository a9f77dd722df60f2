# A constant-velocity Kalman filter per box coordinate (centre, size), its process and measurement
# noise tuned on the training split (nemo_lab.models.fitted.KalmanBox). Not a row of the paper:
# the baseline a user would try first. Image size comes from the data.
stream: kalman
net:
  _target_: nemo_lab.models.fitted.KalmanBox
  t_pred: ${data.t_pred}
task:
  _target_: nemo_lab.lit.box_task.BoxTask
