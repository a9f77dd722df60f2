accelerator: cpu
devices: 1
deterministic: true
