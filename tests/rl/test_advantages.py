"""GAE and the hybrid advantage against hand-worked examples."""

import torch

from dydex.rl.advantages import gae, hybrid_advantage, internal_advantage


def test_gae_with_a_timeout_and_a_termination():
    # One env, 4 steps: step 1 times out (bootstraps on V(final)=2.0), step 3 terminates.
    g, lam = 0.9, 0.5
    r = torch.tensor([[1.0], [0.0], [2.0], [1.0]])
    v = torch.tensor([[0.5], [1.0], [0.2], [0.4]])
    v_next = torch.tensor([[1.0], [2.0], [0.4], [9.0]])  # 9.0 must be ignored: terminated
    term = torch.tensor([[0], [0], [0], [1]])
    trunc = torch.tensor([[0], [1], [0], [0]])
    adv, ret = gae(r, v, v_next, term, trunc, g, lam)
    # Hand-worked:
    d3 = 1.0 - 0.4  # terminated: no bootstrap
    a3 = d3
    d2 = 2.0 + 0.9 * 0.4 - 0.2
    a2 = d2 + g * lam * a3
    d1 = 0.0 + 0.9 * 2.0 - 1.0  # time-out: bootstrap on the final state's value, then cut
    a1 = d1
    d0 = 1.0 + 0.9 * 1.0 - 0.5
    a0 = d0 + g * lam * a1
    torch.testing.assert_close(adv[:, 0], torch.tensor([a0, a1, a2, a3]))
    torch.testing.assert_close(ret, adv + v)


def test_gae_envs_are_independent():
    r = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    v = torch.zeros(2, 2)
    adv, _ = gae(r, v, torch.ones(2, 2), torch.zeros(2, 2), torch.zeros(2, 2), 1.0, 1.0)
    # No ends: A_t = sum of future deltas, delta = r + 1.
    torch.testing.assert_close(adv, torch.tensor([[4.0, 3.0], [2.0, 2.0]]))


def test_internal_advantage_masks_terminations():
    v = torch.tensor([[1.0], [1.0], [1.0]])
    v_next = torch.tensor([[0.5], [3.0], [0.5]])
    term = torch.tensor([[0], [0], [1]])
    ai = internal_advantage(v, v_next, term)
    torch.testing.assert_close(ai[:, 0], torch.tensor([-0.5, 0.0, -1.0]))


def test_hybrid_advantage_equation_14():
    torch.manual_seed(0)
    adv = torch.randn(5, 3)
    v, v_next = torch.randn(5, 3), torch.randn(5, 3)
    term = torch.zeros(5, 3)
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    out = hybrid_advantage(adv, v, v_next, term, 0.01, 0.001, generator=g1)
    noise = torch.randn(5, 3, generator=g2)
    torch.testing.assert_close(out, adv + 0.01 * torch.clamp(v_next - v, max=0.0) + 0.001 * noise)
    # Switched off, it is plain GAE.
    torch.testing.assert_close(hybrid_advantage(adv, v, v_next, term, 0.0, 0.0), adv)
