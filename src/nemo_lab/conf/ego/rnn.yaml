# ego stream: rnn (uncertainty, prior and sizes are set by experiments and the profile)
stream: rnn
