# ego stream: const_vel (uncertainty, prior and sizes are set by experiments and the profile)
stream: const_vel
