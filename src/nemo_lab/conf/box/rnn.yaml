# The box stream (FOL): GRU box encoder (+ GRU flow encoder when the data has flow) -> GRU
# decoder of box offsets whose input holds one sampled ego future per mode when prior=ego
# (nemo_lab.models.fol.FOLNet). A row picks uncertainty and prior. Image size and flow size come
# from the data. CPU sizing: hidden 64, 8 epochs, lr divided by 5 every 3 (paper: every 20).
defaults:
  - _self_
  - uncertainty: none
  - prior: none
stream: rnn
inputs: absolute        # absolute (the paper's FOL) | relative (no motion in, none out: FOLNet)
mean_loss: nll          # Gaussian heads: nll (the means by the beta-NLL; chosen on validation
                        # with the spreads below) | mse (the means by squared error, the spread by
                        # the NLL at the detached means)
size:  # the one place a learned stream's sizes are set (the net gets them; profiles and
       # debug presets set them here)
  embed_dim: 32
  hidden_dim: 64
spread_gradient: 0.0     # Gaussian heads: the share of the spreads' NLL gradient that reaches the
                         # decoder state (0: the means' loss alone trains the network below the
                         # head; chosen on validation, experiments/README.md)
spread_hidden: ${box.size.hidden_dim}  # the spreads' own MLP on that state, this wide (0: rows
                         # of the means' head; chosen on validation)
epochs: 8
prior_spread: false     # row rnn_ae: the ego forecast's spread beside its prior
                        # (net.prior_spread); on the synthetic validation split it did not move
                        # top-1, so off here; profile=kitti turns it on (development split; for
                        # RNN-A it lost there, so rnn_a does not read it: experiments/README.md)
validate_every: 2       # epochs between validations (the best checkpoint is kept); chosen by
                        # replaying the every-epoch validation curves (experiments/README.md)
task:
  _target_: nemo_lab.lit.box_task.BoxTask
  ego_weight: 0.2     # paper, V-B: loss = 0.2 ego + 1.0 box in the joint stage
  box_weight: 1.0
  teacher_schedule: ${sampler.teacher}
  masks: ${sampler.masks}
  draws: ${sampler.draws}
  predictive_first: ${sampler.predictive_first}
  prior_schedule: null  # [start, end]: the probability of the true future ego as the prior in
                        # training, linear over the epochs (null: the ego stream's own always)
  own_prior: draw       # the ego stream's own prior in training: one draw of its forecast (draw)
                        # or its mean path (mean: what conditions top-1 at test)
  detach_prior: true    # no box-loss gradient into the ego stream through its prior
  fitted_prior: mean    # a fitted ego stream's prior (ego=ridge): its mean path for every mode
                        # (mean) or mode k on draw k of its residual Gaussian (draws)
net:
  _target_: nemo_lab.models.fol.FOLNet
  t_pred: ${data.t_pred}
  gaussian: false
  dropout: 0.0
  mc_dropout: false
  ego_dim: 0
  head: residual        # residual (increments beyond Const-Vel) | offset (from the last box, FOL)
  sampler: ${sampler.kind}
  mean_first: ${sampler.mean_first}
  sample_size: false    # false: modes differ in their centre only (true: the size is drawn too)
  nll_beta: 0.5         # beta-NLL weight of the Gaussian loss (0: the paper's NLL; 0.5 chosen on validation)
  mean_loss: ${box.mean_loss}
  spread_gradient: ${box.spread_gradient}
  spread_hidden: ${box.spread_hidden}
  inputs: ${box.inputs}
  components: 1         # > 1: a mixture head, that many box futures with probabilities (top-1:
                        # the most probable; mode k conditioned on ego mode k), relaxed
                        # winner-takes-all + cross-entropy (models/mixture.py); not with an ego
                        # mixture. Not a default: experiments/README.md (validation)
  wta_relax: 0.05       # the mixture's loss weight shared by the components that did not win
  prior_spread: false   # true: each prior step carries the ego forecast's standard deviation
                        # beside it (zero for the true future or a held motion), so the box
                        # stream can learn how far to trust it; Gaussian one-head ego streams
                        # only (row rnn_ae sets it from box.prior_spread)
optimizer:
  _target_: torch.optim.RMSprop
  _partial_: true
  lr: 1.0e-3
lr_schedule:
  _target_: nemo_lab.lit.schedules.StepDecay
  every_epochs: 3
  factor: 0.2
