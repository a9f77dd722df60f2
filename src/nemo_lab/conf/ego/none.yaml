# ego stream: none (uncertainty, prior and sizes are set by experiments and the profile)
stream: none
