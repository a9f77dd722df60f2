"""Plain ``nn.Module`` models (no Lightning inside): ego-motion stream, box stream, baselines."""
