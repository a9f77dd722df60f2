"""Running rows: the config schema and start-up checks, config -> objects (build), the training
pipeline (train), the Hydra apps (app), evaluation, prediction, export, checkpoints, sweeps."""
