# TorchRL's SoftUpdate: Polyak averaging of the target network every update.
kind: soft
tau: 0.005
