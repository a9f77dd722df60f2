"""LightningModules: each owns its models, losses, optimiser schedule and metric objects."""
