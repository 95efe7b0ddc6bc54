# Double DQN (the paper's settings where it gives them).
defaults:
  - network: mlp           # the Q-network: conf/agent/network/<name>.yaml (agent/network=...)
  - target_updater: soft   # conf/agent/target_updater/<name>.yaml (agent/target_updater=hard)
  - _self_

gamma: 0.99
lr: 1.0e-3
batch_size: 64
loss_function: l2          # the paper's squared error
double_dqn: true
max_grad_norm: 10.0        # gradient-norm clipping
compile: auto              # torch.compile the update step (DQNLoss, backward, clipping, Adam, target
                           # update): true, false, or auto: for runs of >= 20,000 updates (compiling
                           # takes ~16 s here; the floats differ from eager in the last bits)
eps_start: 1.0             # epsilon-greedy, linear decay per frame the policy collects after the warm-up
eps_end: 0.05
eps_decay_frames: 5000
