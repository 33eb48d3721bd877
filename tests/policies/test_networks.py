"""Actor networks: two actors side by side as one (`block_diagonal`)."""

import pytest
import torch

from dydex.policies.networks import GaussianActor, block_diagonal


def test_block_diagonal_acts_as_its_actors_side_by_side():
    torch.manual_seed(0)
    a, b = GaussianActor(5, 3, (8, 8, 4)), GaussianActor(7, 2, (8, 8, 4))
    for actor, n in ((a, 10), (b, 30)):  # normalisers that differ and are not the identity
        actor.obs_norm.update(torch.randn(n, actor.obs_norm.mean.numel()) * 3 + 1)
        torch.nn.init.normal_(actor.net[-1].weight)  # a last layer that is not near zero
        actor.log_std.data.uniform_(-3, -1)
    joint = GaussianActor(12, 5, (16, 16, 8))
    joint.load_state_dict(block_diagonal([a.state_dict(), b.state_dict()]))
    x, y = torch.randn(64, 5) * 2, torch.randn(64, 7) * 2
    with torch.no_grad():
        want = torch.cat([a(x), b(y)], dim=1)
        got = joint(torch.cat([x, y], dim=1))
    assert got.shape == (64, 5) and torch.allclose(got, want, atol=1e-5)
    assert torch.equal(joint.log_std, torch.cat([a.log_std, b.log_std]))
    assert float(joint.obs_norm.count) == pytest.approx(10.0)  # the smaller of 10 and 30
    # No unit of the joint network reads the other actor's input.
    w = joint.net[0].weight
    assert torch.count_nonzero(w[:8, 5:]) == 0 and torch.count_nonzero(w[8:, :5]) == 0


def test_block_diagonal_refuses_actors_of_other_depths():
    a, b = GaussianActor(5, 3, (8, 8)), GaussianActor(5, 3, (8, 8, 4))
    with pytest.raises(ValueError, match="block_diagonal: the actors must have the same layers"):
        block_diagonal([a.state_dict(), b.state_dict()])
