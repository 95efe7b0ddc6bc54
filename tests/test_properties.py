"""Property-based: random finite observations never produce NaN or inf."""

import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from tensordict import TensorDict

from safelane.transforms import AdaptiveSafetyReward, NormalizeKinematics, SafetyFeatures

ROWS, FEATURES = 6, 5
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False, width=32)
presence = st.sampled_from([0.0, 1.0])


@st.composite
def observations(draw, batch=2):
    obs = draw(arrays("float32", (batch, ROWS, FEATURES), elements=finite))
    obs[..., 0] = draw(arrays("float32", (batch, ROWS), elements=presence))
    return torch.from_numpy(obs)


@settings(max_examples=150, deadline=None)
@given(before=observations(), after=observations(), lanes=st.integers(1, 6), crashed=st.booleans())
def test_transforms_emit_finite_values(before, after, lanes, crashed):
    features = SafetyFeatures(lanes_count=lanes)
    reward = AdaptiveSafetyReward()
    normalize = NormalizeKinematics()
    state = features._reset(
        TensorDict(batch_size=[2]), TensorDict(observation=before, batch_size=[2])
    )
    step = TensorDict(
        observation=after,
        reward=torch.zeros(2, 1),
        crashed=torch.full((2, 1), crashed),
        batch_size=[2],
    )
    step = features._step(state, step)
    step = reward._call(step)
    step = normalize._call(step)
    for key, value in step.items():
        assert torch.isfinite(value.float()).all(), key
    assert step["observation"].abs().max() <= 1
