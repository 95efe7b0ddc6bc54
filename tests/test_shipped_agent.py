"""The agent shipped in ``agents/`` (issue #21): it loads as a safe agent file, with its shield, and
drives its env greedily without taking an action the shield masks."""

from pathlib import Path

import torch
from torchrl.envs import ExplorationType, set_exploration_type

from safelane import load_agent, load_env, load_policy

SHIPPED = (
    Path(__file__).resolve().parents[1]
    / "agents"
    / "shielded_attention_idm_gap08_exp8_alongside_closing20.pt"
)


def test_the_shipped_agent_is_the_readmes_preset():
    agent = load_agent(SHIPPED)
    assert SHIPPED.stat().st_size < 1_000_000  # a few hundred KB
    assert (
        agent.config["experiment_name"] == "shielded_attention_idm_gap08_exp8_alongside_closing20"
    )
    assert agent.config["shield"]["kind"] == "ttc"
    assert agent.config["shield"]["merge_lookahead"] == 1.0
    assert agent.config["shield"]["merge_alongside"] == 8.0
    assert agent.config["shield"]["merge_closing"] == 20.0
    assert agent.config["env"]["idm_time_gap"] == 0.8  # the ego's own IDM, not the traffic's
    assert agent.config["agent"]["network"]["kind"] == "ego_attention"


def test_the_shipped_agent_drives_with_its_shield():
    policy = load_policy(SHIPPED)
    env = load_env(SHIPPED, scenario="highway-v0")
    try:
        env.set_seed(12345)  # neither an evaluation nor a selection seed
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            episode = env.rollout(1000, policy, break_when_any_done=True)
    finally:
        env.close()
    taken, allowed = episode["action"].bool(), episode["action_mask"]
    shield = next(t for t in env.transform if hasattr(t, "merge_lookahead"))
    # the file's shield, not the default one (merge checks off)
    assert (shield.merge_lookahead, shield.merge_alongside, shield.merge_closing) == (
        1.0,
        8.0,
        20.0,
    )
    assert len(episode) > 1
    assert not (taken & ~allowed).any(), "the shipped agent took an action its shield masks"

    # The mask is the policy's own: forbid the action it prefers and it chooses another.
    step = episode[0].clone()
    preferred = int(step["action"].argmax())
    step["action_mask"] = torch.ones(3, dtype=torch.bool)
    step["action_mask"][preferred] = False
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        masked = policy(step.select(*policy.in_keys))
    assert int(masked["action"].argmax()) != preferred
