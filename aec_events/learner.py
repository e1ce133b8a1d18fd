"""Actor-only natural policy gradient (paper §3.4, after the lab's CActorG).

Torsion does not change the state (gaze), so there is no critic. For a Gaussian policy with mean
mu_theta(s) and fixed sigma, the compatible features are psi = d log pi / d theta =
(a - mu)/sigma^2 * d mu / d theta, and the natural gradient w is the regression of the advantage
on psi. The advantage is ``delta = r - J`` with J the mean reward of the other samples of the
same fixation (the fixation baseline, which removes the scene's effect on the reward). Three
estimators of w, one function each:
- ``fixation_estimate``: fitted on the samples of one fixation alone (minimum norm);
- ``fixation_fisher_estimate``: the same fit, of minimum norm in the metric of the Fisher over
  recent states (the smallest mean-square change of the policy over the gazes it visits);
- ``fisher_estimate``: from running averages of the Fisher matrix E[psi psi^T] and of
  E[psi delta] over recent fixations, solved with a ridge;
- ``lms_estimates``: the lab's running LMS estimate.
Then ``theta <- theta + a_p(k) (w - decay theta)``, clipped, with ``a_p(k) = a_p / (1 + k/K)``.
The parameters are also averaged (exponential moving average) and the average is what
evaluation uses. docs/departures.md says why each estimator exists and which the defaults use.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from .policy import TorsionNet, load_parameters_vector, parameters_vector


ESTIMATORS = ("fixation", "fixation_fisher", "fisher", "lms")


@dataclass
class ActorParams:
    sigma_deg: float = 1.0        # exploration
    lr_natural: float = 0.1       # a_n: LMS rate of the natural-gradient estimate w
    lr_actor: float = 8.0         # a_p: policy step per fixation along w
    decay: float = 1e-5           # weight decay, proportional to the step (a_p * decay)
    max_step: float = 0.1         # clip on ||a_p w|| (parameter units)
    average_horizon: int = 300    # fixations in the parameter average's time constant
    anchor_primary: bool = False  # torsion relative to the primary position (see TorsionNet)
    estimator: str = "fixation"   # "fixation": w from this fixation's samples alone (minimum
    #                               norm); "fixation_fisher": the same, minimum norm in the
    #                               states' Fisher metric; "fisher": running Fisher and gradient
    #                               averages; "lms": running LMS
    fisher_horizon: float = 100.0  # fixations in the time constant of the Fisher averages
    # ridge on the Fisher, relative to its mean diagonal: it keeps the weakly excited
    # directions (the rare corners of the gaze space) from being amplified into a random walk
    fisher_damping: float = 0.1
    anneal_fixations: float = 3000.0  # a_p / (1 + k / this) after k updates; 0: constant step

    def __post_init__(self):
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {self.estimator!r}; known: {', '.join(ESTIMATORS)}")


@dataclass(frozen=True)
class PolicySample:
    """One policy's draws at one gaze: its mean there and the n actions (deg)."""
    mean: float
    actions: np.ndarray


def mean_gradient(net: TorsionNet, state_deg) -> torch.Tensor:
    """d mu / d theta of a net at one state (float64 vector)."""
    net.zero_grad()
    net(torch.as_tensor(state_deg, dtype=torch.float32)).backward()
    return torch.cat([q.grad.reshape(-1) for q in net.parameters()]).double()


def state_gradients(net: TorsionNet, states_deg) -> np.ndarray:
    """d mu / d theta at each of several states (states, params)."""
    return np.stack([mean_gradient(net, s).numpy() for s in states_deg])


def ridged(fisher: np.ndarray, damping: float) -> np.ndarray:
    """F + ridge I, the ridge ``damping`` times F's mean diagonal (the metric the Fisher
    estimators solve with)."""
    ridge = damping * max(float(np.trace(fisher)) / len(fisher), 1e-30)
    return fisher + ridge * np.eye(len(fisher))


def fixation_advantages(rewards: np.ndarray) -> np.ndarray:
    """r_i minus the mean of the other samples of the same fixation (leave-one-out baseline)."""
    rewards = np.asarray(rewards, dtype=np.float64)
    n = len(rewards)
    if n < 2:
        raise ValueError("a fixation baseline needs at least two samples")
    return rewards - (rewards.sum() - rewards) / (n - 1)


class NaturalActor:
    """One torsion policy with its natural-gradient learner and parameter average."""

    def __init__(self, params: ActorParams | None = None, generator: torch.Generator | None = None):
        self.params = params or ActorParams()
        self.net = TorsionNet(generator=generator, anchor_primary=self.params.anchor_primary)
        self.w = torch.zeros_like(parameters_vector(self.net))
        self.average = parameters_vector(self.net)
        self.updates = 0
        n = self.w.numel()
        self.fisher = np.zeros((n, n))      # running E[psi psi^T] ("fisher" estimator)
        self.gradient = np.zeros(n)         # running E[psi delta]

    def mean(self, state_deg) -> float:
        with torch.no_grad():
            return float(self.net(torch.as_tensor(state_deg, dtype=torch.float32)))

    def sample(self, state_deg, n: int, generator: torch.Generator) -> PolicySample:
        """The mean and n actions (degrees) at one state."""
        mu = self.mean(state_deg)
        noise = torch.randn(n, generator=generator, dtype=torch.float64).numpy()
        return PolicySample(mu, mu + self.params.sigma_deg * noise)

    def mean_gradient(self, state_deg) -> torch.Tensor:
        """d mu / d theta at one state (float64 vector)."""
        return mean_gradient(self.net, state_deg)

    def step(self) -> None:
        """theta <- theta + a_p (w - decay theta), clipped; then the parameter average.
        With ``anneal_fixations`` the step shrinks as 1/(1 + k/K), the stochastic-approximation
        schedule that lets the policy settle instead of jittering at the reward's noise level."""
        p = self.params
        theta = parameters_vector(self.net)
        lr = p.lr_actor / (1.0 + self.updates / p.anneal_fixations) if p.anneal_fixations > 0 else p.lr_actor
        step = lr * (self.w - p.decay * theta)
        norm = float(step.norm())
        if not np.isfinite(norm):
            raise FloatingPointError("natural-gradient step is not finite")
        if norm > p.max_step:
            step *= p.max_step / norm
        theta = theta + step
        load_parameters_vector(self.net, theta)
        self.updates += 1
        rate = 1.0 / min(self.updates, p.average_horizon)
        self.average = self.average + rate * (theta - self.average)

    def update(self, state_deg, mu: float, actions: np.ndarray, advantages: np.ndarray) -> None:
        """Learn from the samples of one fixation (all at the same state)."""
        natural_gradient_update([self], state_deg, [mu], [actions], advantages)

    def averaged_net(self) -> TorsionNet:
        net = TorsionNet(anchor_primary=self.params.anchor_primary)
        load_parameters_vector(net, self.average.clone())
        return net

    def state_dict(self) -> dict:
        return {"params": asdict(self.params), "net": self.net.state_dict(), "w": self.w.clone(),
                "average": self.average.clone(), "updates": self.updates,
                "fisher": torch.from_numpy(self.fisher.copy()), "gradient": torch.from_numpy(self.gradient.copy())}

    def load_state_dict(self, state: dict) -> None:
        self.params = ActorParams(**state["params"])
        self.net.load_state_dict(state["net"])
        self.w = state["w"].clone()
        self.average = state["average"].clone()
        self.updates = int(state["updates"])
        if "fisher" in state:  # checkpoints from before the "fisher" estimator lack them
            self.fisher = state["fisher"].numpy().copy()
            self.gradient = state["gradient"].numpy().copy()



def fixation_estimate(grads: np.ndarray, u: np.ndarray, sigma: float) -> np.ndarray:
    """w of one actor from one fixation: its fitted effects ``u`` at each of its states satisfy
    u_c = g_c . w / sigma with ``grads`` (states, params) the dmu/dtheta there; the w of minimum
    norm. (A w carried over from earlier fixations would keep pushing along directions of
    states long gone.)"""
    coef = np.linalg.lstsq(grads @ grads.T, u * sigma, rcond=None)[0]
    return coef @ grads


def fixation_fisher_estimate(actor: "NaturalActor", grads: np.ndarray, u: np.ndarray) -> np.ndarray:
    """w of one actor from one fixation, as ``fixation_estimate`` (g_c . w = u_c sigma at each
    of its states), but of minimum norm in the metric M = F + ridge, F the running average of
    g g^T / sigma^2 over recent states (the Fisher of the Gaussian policy, without the sampling
    noise of psi psi^T): w = M^-1 G^T (G M^-1 G^T)^-1 u sigma. Among the w that make this
    fixation's change, the one that changes the policy least in mean square over the visited
    gazes. The Euclidean minimum norm instead spreads the change along the net's kernel, whose
    linear shapes (pan, tilt) take up ~100 times more of it than second-order ones (pan x tilt,
    Listing's law) at the initial weights."""
    p = actor.params
    sigma = p.sigma_deg
    rate = 1.0 / min(actor.updates + 1, p.fisher_horizon)
    actor.fisher += rate * (grads.T @ grads / (len(grads) * sigma ** 2) - actor.fisher)
    metric_inv_gt = np.linalg.solve(ridged(actor.fisher, p.fisher_damping), grads.T)
    coef = np.linalg.lstsq(grads @ metric_inv_gt, u * sigma, rcond=None)[0]
    return metric_inv_gt @ coef


def fisher_estimate(actor: "NaturalActor", features: np.ndarray, advantages: np.ndarray) -> np.ndarray:
    """w of one actor over recent fixations: fold this fixation's compatible features
    (samples, params) and its own advantages into the actor's running averages of the Fisher
    matrix and of the gradient, then w = (F + ridge)^-1 g."""
    p = actor.params
    rate = 1.0 / min(actor.updates + 1, p.fisher_horizon)
    n = len(advantages)
    actor.fisher += rate * (features.T @ features / n - actor.fisher)
    actor.gradient += rate * (features.T @ advantages / n - actor.gradient)
    return fisher_solution(actor)


def fisher_solution(actor: "NaturalActor") -> np.ndarray:
    """w = (F + ridge)^-1 g of the actor's running Fisher and gradient averages as they stand."""
    return np.linalg.solve(ridged(actor.fisher, actor.params.fisher_damping), actor.gradient)


def lms_estimates(actors, z: np.ndarray, grads: list, delta: np.ndarray) -> list:
    """w of each actor by the lab's sequential LMS over this fixation's samples, starting from
    the actors' running w; the post-saccadic actions only."""
    sigmas = [a.params.sigma_deg for a in actors]
    psis = [z[:, [k]] * grads[k][None, :] / s for k, s in enumerate(sigmas)]
    expected_norm = sum(float(g @ g) / s ** 2 for g, s in zip(grads, sigmas)) + 1e-12
    ws = [a.w.double().numpy().copy() for a in actors]
    rate = actors[0].params.lr_natural
    for i, d in enumerate(delta):  # sequential LMS over the samples
        error = d - sum(float(psi[i] @ w) for psi, w in zip(psis, ws))
        for psi, w in zip(psis, ws):
            w += rate * error * psi[i] / expected_norm
    return ws


def natural_gradient_update(actors, state_deg, mus, actions, advantages, more=()) -> None:
    """One fixation's update of several actors that share one reward.

    ``state_deg, mus, actions``: the state of the samples and each actor's mean and actions
    there; ``more``: further ``(actor_indices, state, mus, actions)`` whose actions also shaped
    these rewards (the pre-saccadic torsion of some actors). The compatible features of the joint
    policy are all of them side by side, so one regression of the advantage on them estimates
    every actor's natural gradient with the others' exploration regressed out: the cyclovergence
    samples, whose effect on the reward is large, add no noise to the weak cycloversion estimate.

    Each actor has its own estimator (``fixation_estimate``, ``fixation_fisher_estimate``,
    ``fisher_estimate``; the running ``lms_estimates`` cannot be mixed with the others).
    """
    observations = [(tuple(range(len(actors))), state_deg, mus, actions), *more]
    delta = np.asarray(advantages, dtype=np.float64)
    # one column per (observation, actor): standardized exploration z, and dmu/dtheta there
    columns = [(n, obs[1], (np.asarray(acts, dtype=np.float64) - mu) / actors[n].params.sigma_deg)
               for obs in observations for n, mu, acts in zip(obs[0], obs[2], obs[3])]
    z = np.stack([c[2] for c in columns], 1)
    grads = [actors[n].mean_gradient(state).numpy() for n, state, _ in columns]
    estimators = {a.params.estimator for a in actors}
    if "lms" in estimators:
        if len(estimators) > 1:
            raise ValueError("the running LMS estimator cannot be mixed with others")
        if more:
            raise ValueError("the running LMS estimator credits the post-saccadic action only")
        ws = lms_estimates(actors, z, grads, delta)
    else:
        # delta_i ~ sum_c z_ic u_c: one joint fit, so each actor's estimate has the others'
        # exploration regressed out
        u, *_ = np.linalg.lstsq(z, delta, rcond=None)
        ws = []
        for n, actor in enumerate(actors):
            mine = [k for k, c in enumerate(columns) if c[0] == n]
            sigma = actor.params.sigma_deg
            if actor.params.estimator == "fixation":
                ws.append(fixation_estimate(np.stack([grads[k] for k in mine]), u[mine], sigma))
            elif actor.params.estimator == "fixation_fisher":
                ws.append(fixation_fisher_estimate(actor, np.stack([grads[k] for k in mine]), u[mine]))
            else:  # "fisher": what is left of the advantage, regressed over many fixations
                others = [k for k in range(len(columns)) if k not in mine]
                own_delta = delta - z[:, others] @ u[others]
                features = sum(z[:, [k]] * grads[k][None, :] for k in mine) / sigma
                ws.append(fisher_estimate(actor, features, own_delta))
    for a, w in zip(actors, ws):
        a.w = torch.from_numpy(np.asarray(w)).float()
        a.step()
