accelerator: gpu
devices: 1
deterministic: false
