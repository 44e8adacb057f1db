"""`GatheredMinibatches` yields exactly RLlib's minibatches (same rows, same order)."""

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.minibatch_utils import MiniBatchCyclicIterator

from rllib_abmapper.algorithms.team.minibatches import GatheredMinibatches, gathered_minibatches


def team_batch(rows: int) -> MultiAgentBatch:
    # A nested observation, as the team env's, and plain columns; the row id is in every one.
    ids = torch.arange(rows)
    data = {
        "obs": {"grid": ids.view(rows, 1, 1).expand(rows, 2, 3).float(), "alive": ids % 2 == 0},
        "actions": ids.view(rows, 1) * 10,
        "pa_mask": (ids.view(rows, 1) % 3).bool(),
    }
    return MultiAgentBatch({"team": SampleBatch(data)}, env_steps=rows)


def as_dict(batch: MultiAgentBatch) -> dict:
    return {mid: dict(b) for mid, b in batch.policy_batches.items()}


def assert_same(a, b) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    else:
        assert torch.equal(torch.as_tensor(a), torch.as_tensor(b))


@settings(max_examples=40, deadline=None)
@given(
    rows=st.integers(1, 40),
    minibatch_size=st.integers(1, 50),
    num_epochs=st.integers(1, 4),
    shuffle=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_the_minibatches_are_rllibs(rows, minibatch_size, num_epochs, shuffle, seed):
    kwargs = {"minibatch_size": minibatch_size, "num_epochs": num_epochs}
    np.random.seed(seed)  # noqa: NPY002 (RLlib shuffles with the global generator)
    rllib = [
        as_dict(m)
        for m in MiniBatchCyclicIterator(
            team_batch(rows), shuffle_batch_per_epoch=shuffle, **kwargs
        )
    ]
    np.random.seed(seed)  # noqa: NPY002 (RLlib shuffles with the global generator)
    batch = team_batch(rows)
    ours = [
        as_dict(m) for m in GatheredMinibatches(batch, shuffle_batch_per_epoch=shuffle, **kwargs)
    ]
    assert len(ours) == len(rllib)
    for a, b in zip(ours, rllib, strict=True):
        assert_same(a, b)
    # The train batch itself is left as it came (RLlib shuffles it in place).
    assert_same(as_dict(batch), as_dict(team_batch(rows)))


def test_only_plain_cyclic_iterators_are_replaced():
    batch = team_batch(10)
    cyclic = MiniBatchCyclicIterator(batch, minibatch_size=4, num_epochs=2)
    assert isinstance(gathered_minibatches(cyclic), GatheredMinibatches)
    batch.policy_batches["team"].enable_slicing_by_batch_id()  # a recurrent module's batch
    kept = MiniBatchCyclicIterator(batch, minibatch_size=4, num_epochs=2)
    assert gathered_minibatches(kept) is kept
    assert gathered_minibatches([batch]) == [batch]
