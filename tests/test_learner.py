import numpy as np
import pytest
import torch

from aec_events.learner import ActorParams, NaturalActor, fixation_advantages


def test_fixation_baseline_is_leave_one_out():
    r = np.array([1.0, 2.0, 3.0, 6.0])
    adv = fixation_advantages(r)
    assert np.allclose(adv, [1 - 11 / 3, 2 - 10 / 3, 3 - 9 / 3, 6 - 2])
    # a constant added to every sample (scene, texture) leaves the advantages unchanged
    assert np.allclose(fixation_advantages(r + 100.0), adv)


@pytest.mark.parametrize("estimator", ["fixation", "fixation_fisher", "fisher"])
def test_policy_gradient_moves_the_mean_toward_the_better_action(estimator):
    gen = torch.Generator().manual_seed(0)
    actor = NaturalActor(ActorParams(lr_actor=2.0, lr_natural=0.1, estimator=estimator), generator=gen)
    state = np.array([10.0, -5.0, 6.0])
    best = 3.0
    start = actor.mean(state)
    for _ in range(300):
        sample = actor.sample(state, 10, gen)
        mu, actions = sample.mean, sample.actions
        rewards = -0.01 * (actions - best) ** 2 + 0.5 * np.random.default_rng(0).normal()  # a fixation-wide nuisance
        actor.update(state, mu, actions, fixation_advantages(rewards))
    end = actor.mean(state)
    assert abs(end - best) < 0.3 < abs(start - best)
    # the parameter average follows
    with torch.no_grad():
        averaged = float(actor.averaged_net()(torch.tensor(state, dtype=torch.float32)))
    assert abs(averaged - best) < 1.0


def test_no_signal_no_drift():
    gen = torch.Generator().manual_seed(1)
    actor = NaturalActor(generator=gen)
    state = np.array([0.0, 0.0, 9.0])
    start = actor.mean(state)
    for _ in range(200):
        sample = actor.sample(state, 10, gen)
        mu, actions = sample.mean, sample.actions
        actor.update(state, mu, actions, fixation_advantages(np.zeros(10)))
    assert abs(actor.mean(state) - start) < 0.02  # only the (tiny) weight decay acts


@pytest.mark.parametrize("estimator, tolerance", [("fixation", 0.2), ("fixation_fisher", 0.2), ("fisher", 0.3)])
def test_learns_a_function_of_the_state_without_interference(estimator, tolerance):
    """Across states, each fixation's update must not undo the others: a linear target over
    random gazes, rewarded at the real reward's scale (about 2e-3 per deg^2), is learned."""
    from aec_events.metrics import evaluation_grid, rmse
    from aec_events.policy_file import net_means
    rng = np.random.default_rng(0)
    gen = torch.Generator().manual_seed(0)
    actor = NaturalActor(ActorParams(lr_actor=10.0, estimator=estimator), generator=gen)
    target = lambda s: s[..., 0] / 10.0  # noqa: E731
    grid = evaluation_grid(9)
    start = rmse(net_means(actor.net, grid), target(grid))
    for _ in range(1500):
        state = np.array([rng.uniform(-25, 25), rng.uniform(-25, 25), rng.uniform(3, 15)])
        sample = actor.sample(state, 10, gen)
        mu, actions = sample.mean, sample.actions
        rewards = -2e-3 * (actions - target(state)) ** 2 + 3e-3 * rng.normal(size=10) + rng.normal()
        actor.update(state, mu, actions, fixation_advantages(rewards))
    assert start > 1.0
    assert rmse(net_means(actor.net, grid), target(grid)) < tolerance


@pytest.mark.parametrize("estimator", ["fixation", "fixation_fisher", "fisher"])
def test_the_pre_saccadic_action_is_credited_at_its_own_state(estimator):
    """The reward depends on the torsion at both gazes: each is learned at its own state."""
    from aec_events.learner import natural_gradient_update
    gen = torch.Generator().manual_seed(2)
    actor = NaturalActor(ActorParams(lr_actor=10.0, estimator=estimator), generator=gen)
    rng = np.random.default_rng(2)
    pre_state, post_state = np.array([-15.0, 10.0, 5.0]), np.array([15.0, -10.0, 9.0])
    for _ in range(400):
        sample = actor.sample(pre_state, 10, gen)
        mu_pre, a_pre = sample.mean, sample.actions
        sample = actor.sample(post_state, 10, gen)
        mu_post, a_post = sample.mean, sample.actions
        rewards = -2e-3 * ((a_pre - 2.0) ** 2 + (a_post + 1.0) ** 2) + rng.normal()
        natural_gradient_update([actor], post_state, [mu_post], [a_post], fixation_advantages(rewards),
                                more=(((0,), pre_state, [mu_pre], [a_pre]),))
    assert abs(actor.mean(pre_state) - 2.0) < 0.3
    assert abs(actor.mean(post_state) + 1.0) < 0.3


def test_the_fixation_fisher_estimate_makes_the_fitted_change_with_the_least_change_over_the_states():
    """It satisfies the fixation's constraints as the Euclidean estimate does, and of all w that
    do it has the least norm in the Fisher metric (plus ridge) of the states seen; with an
    identity metric it is the Euclidean estimate."""
    from aec_events.learner import fixation_estimate, fixation_fisher_estimate
    rng = np.random.default_rng(3)
    actor = NaturalActor(ActorParams(estimator="fixation_fisher", fisher_horizon=1e9),
                         generator=torch.Generator().manual_seed(3))
    n = actor.w.numel()
    seen = np.stack([actor.mean_gradient(s).numpy() for s in rng.uniform([-25, -25, 3], [25, 25, 15], (300, 3))])
    for g in seen[:-2]:   # the running metric of the states seen before this fixation
        fixation_fisher_estimate(actor, g[None, :], np.zeros(1))
        actor.updates += 1   # as each update's step counts it
    grads, u = seen[-2:], np.array([0.7, -0.2])
    w = fixation_fisher_estimate(actor, grads, u)
    assert np.allclose(grads @ w, u * actor.params.sigma_deg)
    ridge = actor.params.fisher_damping * np.trace(actor.fisher) / n
    metric = actor.fisher + ridge * np.eye(n)
    null = np.linalg.svd(grads)[2][2:].T      # directions that keep the constraints
    for _ in range(20):
        other = w + null @ rng.normal(size=null.shape[1]) * 0.01
        assert other @ metric @ other > w @ metric @ w
    euclidean = fixation_estimate(grads, u, actor.params.sigma_deg)
    assert not np.allclose(w, euclidean, rtol=0.1)
    identity = NaturalActor(ActorParams(estimator="fixation_fisher", fisher_damping=1e6),
                            generator=torch.Generator().manual_seed(3))
    assert np.allclose(fixation_fisher_estimate(identity, grads, u), euclidean, rtol=1e-4, atol=1e-8)


@pytest.mark.parametrize("policy,anchor_primary", [("cycloversion", True), ("cyclovergence", False)])
def test_a_torsion_net_can_hold_listings_law(policy, anchor_primary):
    """The policy nets have the capacity for the law: fitted to it by regression on training's
    states they reach it on the evaluation grid, so a learned policy short of it is the learner's."""
    from aec_events.geometry import listing_l2
    from aec_events.metrics import evaluation_grid, l2_shape
    from aec_events.policy import TorsionNet
    from aec_events.policy_file import net_means
    rng = np.random.default_rng(0)
    states = np.stack([rng.uniform(-25, 25, 4000), rng.uniform(-25, 25, 4000), rng.uniform(3, 15, 4000)], 1)
    target = torch.tensor([listing_l2(*s, 0.0)[0 if policy == "cycloversion" else 1] for s in states],
                          dtype=torch.float32)
    net = TorsionNet(generator=torch.Generator().manual_seed(0), anchor_primary=anchor_primary)
    optimizer = torch.optim.Adam(net.parameters(), 1e-2)
    x = torch.tensor(states, dtype=torch.float32)
    for _ in range(2000):
        optimizer.zero_grad()
        ((net(x) - target) ** 2).mean().backward()
        optimizer.step()
    grid = evaluation_grid(15)
    rmse, fit = l2_shape(policy, net_means(net, grid), grid, 0.0)
    assert rmse < 0.05 and abs(fit["f"] - (-0.5 if policy == "cycloversion" else 0.5)) < 0.01
