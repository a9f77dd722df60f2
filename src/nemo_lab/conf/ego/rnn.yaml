# The ego-motion stream: MLP embedding -> GRU encoder over the past odometry -> autoregressive
# GRU decoder (nemo_lab.models.ego.EgoMotionNet). A row picks the subgroups: odometry (imu | orb)
# and uncertainty (none | aleatoric | epistemic | both). Sizes and schedule are sized for a 2-core
# CPU: hidden 64 (the paper gives none; the public FOL code uses 512), 15 epochs with the lr halved
# every 3 (paper: ~100 epochs, halved every 20); profile=paper sets the paper's.
defaults:
  - _self_
  - odometry: imu
  - uncertainty: none
stream: rnn
size:  # the one place a learned stream's sizes are set (the net gets them; profiles and
       # debug presets set them here)
  embed_dim: 32
  hidden_dim: 64
spread_gradient: 0.0     # Gaussian heads: the share of the spreads' NLL gradient that reaches the
                         # decoder state (0: the means' loss alone trains the network below the
                         # head; chosen on validation, experiments/README.md)
spread_hidden: ${ego.size.hidden_dim}  # the spreads' own MLP on that state, this wide (0: rows
                         # of the means' head; chosen on validation)
epochs: 15
net:
  _target_: nemo_lab.models.ego.EgoMotionNet
  dim: ${ego.odometry.dim}
  t_pred: ${data.t_pred}
  gaussian: false      # uncertainty: aleatoric -> bivariate Gaussian head, NLL
  dropout: 0.0         # uncertainty: epistemic -> 0.2, one mask per mode
  mc_dropout: false    # uncertainty: epistemic -> dropout kept on at test
  head: residual       # residual (change from the last observed odometry) | absolute; chosen
                       # on validation (experiments/README.md)
  sampler: ${sampler.kind}
  mean_first: ${sampler.mean_first}
  nll_beta: 0.5        # beta-NLL weight of the Gaussian loss (0: the paper's NLL; 0.5 chosen on validation)
  mean_loss: nll        # Gaussian heads: nll (the means by the beta-NLL too) | mse (the means by
                        # squared error, the spread by the NLL at the detached means)
  spread_gradient: ${ego.spread_gradient}
  spread_hidden: ${ego.spread_hidden}
  components: 1        # > 1: a mixture head, that many futures with probabilities (top-1: the
                       # most probable), relaxed winner-takes-all + cross-entropy (models/mixture.py)
  wta_relax: 0.05      # the mixture's loss weight shared by the components that did not win
task:
  _target_: nemo_lab.lit.ego_task.EgoTask
  teacher_schedule: ${sampler.teacher}
  masks: ${sampler.masks}
  draws: ${sampler.draws}
  predictive_first: ${sampler.predictive_first}
optimizer:
  _target_: torch.optim.RMSprop
  _partial_: true
  lr: 1.0e-3
lr_schedule:
  _target_: nemo_lab.lit.schedules.StepDecay
  every_epochs: 3
  factor: 0.5
