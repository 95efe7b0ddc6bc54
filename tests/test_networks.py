"""The Q-networks of ``conf/agent/network/``: the ego-attention network reads the vehicles as a set."""

import doctest
import inspect

import pytest
import torch
from conftest import run_script

import safelane.networks.attention
from safelane.networks import EgoAttentionQNetwork
from safelane.validation import ConfigError, validate_train_config

VEHICLES, FEATURES, ACTIONS = 10, 5, 3


@pytest.fixture
def net():
    torch.manual_seed(0)
    return EgoAttentionQNetwork(observation_shape=(VEHICLES, FEATURES), num_actions=ACTIONS)


def scene(*batch, present=6, generator_seed=1):
    """Observation rows as ``NormalizeKinematics`` writes them: values in [-1, 1], the ego first
    (x = 0), ``present`` vehicles in all (the ego included), then zero rows with presence 0."""
    g = torch.Generator().manual_seed(generator_seed)
    obs = torch.rand(*batch, VEHICLES, FEATURES, generator=g) * 2 - 1
    obs[..., 0] = 0.0
    obs[..., :present, 0] = 1.0
    obs[..., present:, 1:] = 0.0
    obs[..., 0, 1] = 0.0
    return obs


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_q_values_have_the_batch_shape(net, batch):
    values = net(scene(*batch))
    assert values.shape == (*batch, ACTIONS)
    assert torch.isfinite(values).all()
    # each batch entry is computed on its own: the same as one scene at a time
    flat = scene(*batch).reshape(-1, VEHICLES, FEATURES)
    singles = torch.stack([net(obs) for obs in flat]).reshape(*batch, ACTIONS)
    torch.testing.assert_close(values, singles)


def test_the_order_of_the_other_vehicles_does_not_matter(net):
    obs = scene(8)
    for seed in range(3):
        order = torch.randperm(VEHICLES - 1, generator=torch.Generator().manual_seed(seed)) + 1
        permuted = torch.cat([obs[:, :1], obs[:, order]], dim=1)
        assert not torch.equal(permuted, obs)
        torch.testing.assert_close(net(permuted), net(obs), rtol=1e-5, atol=1e-6)


def test_absent_vehicles_do_not_matter(net):
    obs = scene(8, present=4)
    garbage = obs.clone()
    garbage[:, 4:, 1:] = torch.randn(8, VEHICLES - 4, FEATURES - 1) * 100  # presence stays 0
    assert torch.equal(net(garbage), net(obs))
    assert torch.equal(net.attention_weights(garbage), net.attention_weights(obs))


def test_an_empty_road_gives_finite_values_from_the_ego_alone(net):
    empty = scene(5, present=1)
    values = net(empty)
    assert torch.isfinite(values).all()
    weights = net.attention_weights(empty)
    assert torch.equal(weights[..., 0], torch.ones(5, 2))  # all attention on the ego
    garbage = empty.clone()
    garbage[:, 1:, 1:] = torch.randn(5, VEHICLES - 1, FEATURES - 1)
    assert torch.equal(net(garbage), values)


def test_the_ego_row_and_present_vehicles_matter(net):
    obs = scene(8)
    moved_ego = obs.clone()
    moved_ego[:, 0, 2:] = -moved_ego[:, 0, 2:]  # the ego's lane position and speeds
    assert not torch.allclose(net(moved_ego), net(obs))
    other_moved = obs.clone()
    other_moved[:, 1, 1:] = -other_moved[:, 1, 1:]  # one present vehicle elsewhere
    assert not torch.allclose(net(other_moved), net(obs))
    appeared = scene(8, present=4)
    appeared[:, 4] = torch.tensor([1.0, 0.1, 0.0, -0.2, 0.0])  # a fifth vehicle comes in range
    assert not torch.allclose(net(appeared), net(scene(8, present=4)))


def test_attention_weights_are_a_distribution_over_present_vehicles(net):
    weights = net.attention_weights(scene(2, 3, present=7))
    assert weights.shape == (2, 3, 2, VEHICLES)  # (*batch, heads, vehicles)
    torch.testing.assert_close(weights.sum(-1), torch.ones(2, 3, 2))
    assert (weights[..., 7:] == 0).all() and (weights[..., :7] > 0).all()


def test_gradients_reach_every_parameter(net):
    net(scene(4)).sum().backward()
    for name, parameter in net.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"heads": 0}, r"^heads=0 is out of range"),
        ({"heads": 3}, r"^feature_size=64 is out of range: must be divisible by heads=3"),
        ({"feature_size": 1.5}, r"^feature_size=1.5 is out of range"),
        ({"embedding_sizes": []}, r"^embedding_sizes=\[\] is out of range"),
        ({"embedding_sizes": [64, 0]}, r"^embedding_sizes=\[64, 0\] is out of range"),
        ({"embedding_sizes": [32]}, r"^embedding_sizes=\[32\] .*feature_size=64"),
        ({"output_sizes": [-1]}, r"^output_sizes=\[-1\] is out of range"),
        ({"num_actions": 0}, r"^num_actions=0 is out of range"),
        ({"observation_shape": (10,)}, r"^observation_shape=\(10,\) is out of range"),
    ],
)
def test_bad_arguments_are_value_errors_naming_them(kwargs, message):
    arguments = {"observation_shape": (VEHICLES, FEATURES), "num_actions": ACTIONS, **kwargs}
    with pytest.raises(ValueError, match=message):
        EgoAttentionQNetwork(**arguments)


def test_a_linear_output_head_is_allowed():
    net = EgoAttentionQNetwork((VEHICLES, FEATURES), ACTIONS, output_sizes=[])
    assert net(scene(2)).shape == (2, ACTIONS)


def test_a_dueling_head_splits_q_into_value_and_mean_free_advantages():
    torch.manual_seed(0)
    net = EgoAttentionQNetwork((VEHICLES, FEATURES), ACTIONS, dueling=True)
    obs = scene(6)
    q = net(obs)
    features = net._attend(obs, need_weights=False)[0]
    advantages = net.output(features)
    torch.testing.assert_close(q.mean(dim=-1, keepdim=True), net.value(features))
    torch.testing.assert_close(
        q - q.mean(dim=-1, keepdim=True), advantages - advantages.mean(-1, True)
    )
    # both heads learn: a loss on one action's Q reaches the value and the advantage layers
    q[:, 0].sum().backward()
    assert net.value[0].weight.grad.abs().sum() > 0 and net.output[0].weight.grad.abs().sum() > 0
    plain = EgoAttentionQNetwork((VEHICLES, FEATURES), ACTIONS)
    assert plain.value is None and "value" not in str(list(plain.state_dict()))


def test_the_dueling_switch_is_checked(compose_config):
    cfg = compose_config("agent/network=attention", "agent.network.dueling=1")
    with pytest.raises(ConfigError, match=r"^agent.network.dueling=1 is out of range"):
        validate_train_config(cfg)
    validate_train_config(compose_config("agent/network=attention", "agent.network.dueling=true"))


def test_the_config_defaults_are_the_constructors_and_rl_agents(compose_config):
    network = compose_config("agent/network=attention").agent.network
    assert network.kind == "ego_attention"
    defaults = {
        name: p.default
        for name, p in inspect.signature(EgoAttentionQNetwork).parameters.items()
        if p.default is not p.empty
    }
    assert {k: v for k, v in network.items() if k != "kind"} == {
        k: list(v) if isinstance(v, tuple) else v for k, v in defaults.items()
    }
    # rl-agents' scripts/configs/HighwayEnv/agents/DQNAgent/ego_attention.json
    assert (list(network.embedding_sizes), network.heads, network.feature_size) == ([64, 64], 2, 64)
    assert list(network.output_sizes) == [64, 64]


def test_the_config_check_reports_the_networks_message(compose_config):
    cfg = compose_config("agent/network=attention", "agent.network.heads=3")
    with pytest.raises(ConfigError, match=r"^agent.network.feature_size=64 .* heads=3$"):
        validate_train_config(cfg)
    validate_train_config(compose_config("agent/network=attention"))


def test_the_docstring_example_runs():
    result = doctest.testmod(safelane.networks.attention, raise_on_error=False, verbose=False)
    assert result.attempted >= 3 and result.failed == 0


# -- end to end: train.py, the checkpoint, load_policy, evaluate.py ---------------------------------


def test_train_load_policy_and_evaluate_with_the_attention_network(tmp_path):
    from torchrl.envs import ExplorationType, set_exploration_type

    from safelane import load_agent, load_policy
    from safelane.env import make_env

    run_dir = tmp_path / "run"
    out = run_script(
        "train.py", "experiment=smoke", "agent/network=attention", f"hydra.run.dir={run_dir}"
    )
    assert out.returncode == 0, out.stderr
    path = run_dir / "checkpoints" / "checkpoint_60.pt"
    agent = load_agent(path)
    assert agent.config["agent"]["network"]["kind"] == "ego_attention"
    policy = load_policy(path)
    assert isinstance(policy.module[0].module, EgoAttentionQNetwork)
    env = make_env(agent.config["env"], agent.config["reward"], agent.config["metrics"], seed=7)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = env.rollout(5, policy)
        values = policy(rollout.select("observation"))["action_value"]
    env.close()
    assert torch.isfinite(values).all()
    assert torch.equal(rollout["action"].argmax(-1), values.argmax(-1))  # greedy

    out = run_script("evaluate.py", f"checkpoint={path}", "eval=smoke", f"output_dir={tmp_path}/e")
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "e" / "report.md").is_file()
