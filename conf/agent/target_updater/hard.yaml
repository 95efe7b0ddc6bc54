# TorchRL's HardUpdate: the target network is a copy of the online one every `interval` updates.
kind: hard
interval: 500   # [updates]
