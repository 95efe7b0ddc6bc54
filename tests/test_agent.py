"""The agent's TorchRL components behave as the paper's algorithm requires."""

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import OneHot

from safelane.agent import make_actor, make_exploration, make_loss, make_target_updater
from safelane.replay import make_replay_buffer, write_priorities
from safelane.trainer import optimisation_step

SPEC = OneHot(3)
OBS = (1, 4)  # observation rows x features


def agent_cfg(**overrides):
    cfg = dict(
        network={"kind": "mlp", "hidden_sizes": [8, 8]},
        gamma=0.9,
        lr=1e-3,
        batch_size=16,
        loss_function="l2",
        double_dqn=True,
        max_grad_norm=1.0,
        target_updater={"kind": "soft", "tau": 0.1},
        eps_start=1.0,
        eps_end=0.05,
        eps_decay_frames=100,
    )
    if "hidden_sizes" in overrides:
        cfg["network"]["hidden_sizes"] = overrides.pop("hidden_sizes")
    if "tau" in overrides:
        cfg["target_updater"]["tau"] = overrides.pop("tau")
    cfg.update(overrides)
    return OmegaConf.create(cfg)


def transitions(n, reward=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    action = torch.nn.functional.one_hot(torch.randint(3, (n,), generator=g), 3)
    return TensorDict(
        {
            "observation": torch.randn(n, *OBS, generator=g),
            "action": action,
            "next": {
                "observation": torch.randn(n, *OBS, generator=g),
                "reward": torch.zeros(n, 1) if reward is None else reward,
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )


def replay_cfg(kind="prioritized", alpha=0.6):
    return OmegaConf.create(
        dict(kind=kind, capacity=1000, alpha=alpha, beta_start=0.4, beta_end=1.0, priority_eps=1e-6)
    )


def test_epsilon_decays_linearly_to_its_floor():
    actor = make_actor(agent_cfg(), OBS, SPEC)
    _, egreedy = make_exploration(agent_cfg(), actor, SPEC)
    assert egreedy.eps.item() == pytest.approx(1.0)
    egreedy.step(50)
    assert egreedy.eps.item() == pytest.approx(1.0 - 0.95 * 50 / 100, rel=1e-5)
    egreedy.step(50)
    assert egreedy.eps.item() == pytest.approx(0.05, rel=1e-5)
    egreedy.step(500)
    assert egreedy.eps.item() == pytest.approx(0.05, rel=1e-5)


def test_double_dqn_target_uses_online_argmax_and_target_value():
    cfg = agent_cfg(hidden_sizes=[])  # a single linear layer: Q(s) = W s + b
    actor = make_actor(cfg, (1, 1), SPEC)
    loss = make_loss(cfg, actor, SPEC)
    weight, bias = list(actor.parameters())
    with torch.no_grad():
        # target network: Q_target(s) = [3, 1, 2] s  (its own argmax would be action 0)
        weight.copy_(torch.tensor([[3.0], [1.0], [2.0]]))
        bias.zero_()
    make_target_updater(agent_cfg(target_updater={"kind": "hard", "interval": 1}), loss).step()
    with torch.no_grad():
        # online network: Q(s) = [1, 2, 5] s  (its argmax at s' = 1 is action 2)
        weight.copy_(torch.tensor([[1.0], [2.0], [5.0]]))
    sample = TensorDict(
        {
            "observation": torch.tensor([[[2.0]]]),
            "action": torch.tensor([[0, 1, 0]]),
            "next": {
                "observation": torch.tensor([[[1.0]]]),
                "reward": torch.tensor([[0.5]]),
                "done": torch.tensor([[False]]),
                "terminated": torch.tensor([[False]]),
            },
        },
        batch_size=[1],
    )
    out = loss(sample)
    q_taken = 2.0 * 2.0  # online Q(s=2, a=1)
    next_action = 2  # online argmax at s' = 1
    target = 0.5 + 0.9 * (2.0 * 1.0)  # r + gamma * Q_target(s', argmax_online) = 0.5 + 0.9 * 2
    assert next_action == 2
    assert out["loss"].item() == pytest.approx((q_taken - target) ** 2)
    assert sample["td_error"].item() == pytest.approx((q_taken - target) ** 2)
    vanilla_target = 0.5 + 0.9 * 3.0  # max of the target network: what plain DQN would use
    assert out["loss"].item() != pytest.approx((q_taken - vanilla_target) ** 2)


def test_soft_update_moves_target_by_tau():
    cfg = agent_cfg(tau=0.1)
    actor = make_actor(cfg, OBS, SPEC)
    loss = make_loss(cfg, actor, SPEC)
    updater = make_target_updater(cfg, loss)
    before = loss.target_value_network_params.clone()
    with torch.no_grad():
        for p in loss.value_network_params.values(True, True):
            p.add_(1.0)
    online = loss.value_network_params.clone()
    updater.step()
    after = loss.target_value_network_params
    for key in before.keys(True, True):
        expected = before[key] + 0.1 * (online[key] - before[key])
        torch.testing.assert_close(after[key], expected)


def test_gradient_clipping_bounds_the_norm():
    cfg = agent_cfg(max_grad_norm=0.5)
    actor = make_actor(cfg, OBS, SPEC)
    loss = make_loss(cfg, actor, SPEC)
    optimizer = torch.optim.SGD(loss.parameters(), lr=0.0)  # lr 0: look at the gradients only
    sample = transitions(16, reward=torch.full((16, 1), 1000.0))
    _, grad_norm = optimisation_step(loss, optimizer, sample, max_grad_norm=0.5)
    assert grad_norm > 0.5  # the raw gradient was larger ...
    clipped = torch.norm(
        torch.stack([p.grad.norm() for p in loss.parameters() if p.grad is not None])
    )
    assert clipped.item() == pytest.approx(0.5, rel=1e-4)  # ... and was clipped to the bound


def test_priorities_store_abs_td_error_to_the_configured_alpha():
    rb = make_replay_buffer(replay_cfg(alpha=0.6), batch_size=4)
    rb.extend(transitions(4))
    sample = rb.sample()
    sample.set("td_error", torch.full((4, 1), 4.0))  # squared TD error, as DQNLoss writes it
    write_priorities(rb, sample["index"], sample["td_error"])
    stored = torch.as_tensor(rb.sampler._sum_tree[sample["index"][0].item()])
    assert stored.item() == pytest.approx((2.0 + 1e-6) ** 0.6, rel=1e-5)  # |delta|^alpha


def test_per_priorities_change_and_high_td_error_is_sampled_more():
    torch.manual_seed(0)
    cfg = agent_cfg()
    actor = make_actor(cfg, OBS, SPEC)
    loss = make_loss(cfg, actor, SPEC)
    optimizer = torch.optim.Adam(loss.parameters(), lr=0.0)  # keep the TD errors fixed
    rb = make_replay_buffer(replay_cfg(alpha=1.0), batch_size=32)
    reward = torch.zeros(64, 1)
    reward[7] = 50.0  # one transition with a huge TD error
    rb.extend(transitions(64, reward=reward))
    tree_before = torch.tensor([rb.sampler._sum_tree[i] for i in range(64)])
    for _ in range(40):
        sample = rb.sample()
        optimisation_step(loss, optimizer, sample, max_grad_norm=10.0)
        write_priorities(rb, sample["index"], sample["td_error"])
    tree_after = torch.tensor([rb.sampler._sum_tree[i] for i in range(64)])
    assert not torch.equal(tree_before, tree_after)
    draws = torch.cat([rb.sample()["index"] for _ in range(100)])
    share_of_7 = (draws == 7).float().mean().item()
    assert share_of_7 > 10 / 64, share_of_7  # uniform would give 1/64


def test_importance_weights_reach_the_loss():
    cfg = agent_cfg()
    actor = make_actor(cfg, OBS, SPEC)
    loss = make_loss(cfg, actor, SPEC)
    rb = make_replay_buffer(replay_cfg(alpha=1.0), batch_size=16)
    reward = torch.linspace(0, 10, 32).unsqueeze(-1)
    rb.extend(transitions(32, reward=reward))
    first = rb.sample()
    loss(first)
    write_priorities(rb, first["index"], first["td_error"])
    sample = rb.sample()
    weights = sample["priority_weight"]
    assert not torch.allclose(weights, weights[0].expand_as(weights))  # non-uniform IS weights
    weighted = loss(sample)["loss"]
    per_sample = sample["td_error"].squeeze(-1)  # squared TD errors = the l2 loss per sample
    expected = (weights * per_sample).sum() / weights.sum()
    assert weighted.item() == pytest.approx(expected.item(), rel=1e-5)
    assert weighted.item() != pytest.approx(per_sample.mean().item(), rel=1e-3)


def test_uniform_buffer_has_no_priorities():
    rb = make_replay_buffer(replay_cfg("uniform"), batch_size=8)
    rb.extend(transitions(16))
    sample = rb.sample()
    assert "priority_weight" not in sample.keys()  # noqa: SIM118
    write_priorities(rb, sample["index"], torch.ones(8))  # a no-op


def test_unknown_kinds_are_rejected_from_the_registries(compose_config):
    """Every component slot names its choice by ``kind``, checked against the slot's registry."""
    from safelane.agent import TARGET_UPDATERS
    from safelane.env import REWARDS
    from safelane.logs import LOGGERS
    from safelane.registry import NETWORKS, SHIELDS
    from safelane.replay import REPLAY_BUFFERS
    from safelane.validation import ConfigError, validate_train_config

    for slot, registry in [
        ("replay", REPLAY_BUFFERS),
        ("agent.target_updater", TARGET_UPDATERS),
        ("agent.network", NETWORKS),
        ("shield", SHIELDS),
        ("reward", REWARDS),
        ("logger", LOGGERS),
    ]:
        with pytest.raises(ConfigError, match=f"^{slot}.kind='lifo'") as error:
            validate_train_config(compose_config(f"{slot}.kind=lifo"))
        assert str(registry.names()) in str(error.value)  # the choices come from the registry


def test_the_update_step_compiles_by_the_runs_budget():
    """``agent.compile: auto`` compiles for long runs only (a compile costs seconds), decided by
    the budget, so a resumed run takes its original's path."""
    from safelane.trainer import AUTO_COMPILE_MIN_UPDATES, compiles

    assert not compiles("auto", AUTO_COMPILE_MIN_UPDATES - 1)
    assert compiles("auto", AUTO_COMPILE_MIN_UPDATES)
    assert compiles(True, 1) and not compiles(False, 10**9)
