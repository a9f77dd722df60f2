# Ridge regression from the past boxes (relative to the last observed one) to the future offsets,
# closed form, its penalty chosen on the validation split (nemo_lab.models.fitted.RidgeBox).
# Not a row of the paper: the baseline a user would try first.
stream: ridge
net:
  _target_: nemo_lab.models.fitted.RidgeBox
  t_obs: ${data.t_obs}
  t_pred: ${data.t_pred}
task:
  _target_: nemo_lab.lit.box_task.BoxTask
