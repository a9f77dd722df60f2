# Lightning DDP; on CPU this uses gloo (trainer.accelerator=cpu trainer.devices=2).
accelerator: auto
devices: 2
strategy: ddp
deterministic: false
