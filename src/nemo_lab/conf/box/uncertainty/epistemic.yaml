# @package box.net
# Epistemic: dropout before the head, one mask per mode, kept on at test (MC dropout).
dropout: 0.2
mc_dropout: true
