"""What each saccade asks of the cycloversion, by geometry, and what compromise a run's saccades
make of it (docs/experiments.md, "Each saccade asks for the torsion of a minimal rotation").

The target's pre- and post-saccadic images agree when the eye turns about the axis perpendicular
to its old and new lines of sight (a minimal rotation). From a gaze g0 on Listing's law to g1
that adds ``minimal_rotation_torsion(g0, g1)`` to Listing's change of torsion: to second order
-(p0 t1 - t0 p1) / 2 (pan, tilt in rad), Helmholtz's half-angle rule. No torsion law can meet
it on every saccade, so a learner scored on the change settles on a compromise, which depends
on the saccades it makes.

    PYTHONPATH=scripts python scripts/saccade_geometry.py probe CHECKPOINT [FIXATIONS]
        each fixation's best post-saccadic cycloversion shift from Eq. 1 (the pre-saccadic one at
        Eq. 1's) under the checkpoint's frozen code, against the minimal rotation's torsion
    python scripts/saccade_geometry.py compromise POLICY_FILE [...]
        the least-squares torsion over the run's own pairs of successive gazes (visited_states)
        and its distance from Listing's law; the gaze's step sizes and autocorrelations
    PYTHONPATH=scripts python scripts/saccade_geometry.py directions CHECKPOINT [FIXATIONS]
        each fixation's reward over a 3 x 3 design of pre- and post-saccadic cycloversion shifts
        about Eq. 1 (frozen code), fitted by a quadratic: whether it depends on the change alone,
        the f at which the fixations' rewards sum to a top, and what horizontal, oblique and
        vertical saccades ask of f; the reward's curvature against the saccade's amplitude
    PYTHONPATH=scripts python scripts/saccade_geometry.py balance CHECKPOINT [FIXATIONS]
        the same fixations' pulls on f weighted as the reward's gradient weighs them and as the
        checkpoint's cycloversion learner does (its update of least norm, Euclidean and in the
        states' Fisher metric, projected on f): the f where each set of pulls cancels
"""
import sys

import numpy as np
import torch

from aec_events.geometry import eye_rotation, helmholtz_from_rotation, listing_l2
from aec_events.metrics import PAN_RANGE, TILT_RANGE, quadratic_fit

SHIFTS_DEG = np.array([-4.0, -2.0, 0.0, 2.0, 4.0])
DEGREE = 4   # of the polynomial the compromise is fitted with: freer than Eq. 8's quadratic


def minimal_rotation_torsion(g0_deg, g1_deg) -> float:
    """Torsion (deg) beyond Listing's change that a saccade from g0 to g1 (pan, tilt in deg; both
    on Listing's law, Eq. 1) needs for the target's images to agree: the post-saccadic eye
    turned from the pre-saccadic one by the minimal rotation, as a Helmholtz torsion."""
    (p0, t0), (p1, t1) = g0_deg, g1_deg
    R0 = eye_rotation(t0, p0, float(listing_l2(p0, t0, 0.0)[0]))
    R1 = _minimal_rotation(R0[:, 2], eye_rotation(t1, p1)[:, 2]) @ R0   # on g1's line of sight
    return float(helmholtz_from_rotation(R1)[2] - listing_l2(p1, t1, 0.0)[0])


def _minimal_rotation(a, b) -> np.ndarray:
    """The rotation about a x b that takes unit vector a to unit vector b (Rodrigues)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis, c = np.cross(a, b), float(a @ b)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def second_order_torsion(g0_deg, g1_deg) -> np.ndarray:
    """-(p0 t1 - t0 p1) / 2 in deg, the minimal rotation's torsion to second order (broadcasts
    over (..., 2) arrays of pan, tilt in deg)."""
    g0, g1 = np.radians(g0_deg), np.radians(g1_deg)
    return np.degrees(-0.5 * (g0[..., 0] * g1[..., 1] - g0[..., 1] * g1[..., 0]))


def probe(checkpoint: str, n_fix: int) -> None:
    from probes import commands, frozen_run, rewards
    run, frozen = frozen_run(checkpoint)
    o = run.config.offset_deg
    tops, curvatures, asked = [], [], []
    for _ in range(n_fix):
        delivery = run.source.next()
        pre_state, post_state = delivery.joints_pre.as_array(), delivery.joints_post.as_array()
        pre = tuple(float(v) for v in listing_l2(*pre_state, o))
        post = np.tile([float(v) for v in listing_l2(*post_state, o)], (len(SHIFTS_DEG), 1))
        post[:, 0] += SHIFTS_DEG
        r = rewards(run, frozen, delivery, commands(post, [pre] * len(SHIFTS_DEG)))
        a, b, _ = np.polyfit(SHIFTS_DEG, r, 2)
        if a < 0 and abs(b / (2 * a)) < 2 * SHIFTS_DEG.max():   # a top within reach
            tops.append(-b / (2 * a))
            curvatures.append(-2 * a)
            asked.append(minimal_rotation_torsion(pre_state[:2], post_state[:2]))
    run.source.close()
    tops, w, asked = np.array(tops), np.array(curvatures), np.array(asked)
    print(f"{checkpoint}: {len(tops)} of {n_fix} fixations with a top")
    print(f"  sd of the best shift {tops.std():.2f} deg, of the minimal rotation's torsion {asked.std():.2f} deg")
    print(f"  r {np.corrcoef(tops, asked)[0, 1]:.2f}, slope {np.polyfit(asked, tops, 1)[0]:.2f}, "
          f"slope weighted by curvature {np.sum(w * asked * tops) / np.sum(w * asked ** 2):.2f}")


DESIGN_DEG = np.array([(pre, post) for pre in (-3.0, 0.0, 3.0) for post in (-3.0, 0.0, 3.0)])


def fixation_designs(checkpoint: str, n_fix: int) -> tuple:
    """Under the checkpoint's frozen code, each fixation's reward over the 3 x 3 design of pre-
    and post-saccadic cycloversion shifts about Eq. 1, fitted by a quadratic. Returns the run,
    the states (fixations, 6: P, T, V pre, then post) and the coefficients (fixations, 6:
    A c1^2 + B c0^2 + C c0 c1 + D c1 + E c0 + const)."""
    from probes import commands, frozen_run, rewards
    run, frozen = frozen_run(checkpoint)
    o = run.config.offset_deg
    c0, c1 = DESIGN_DEG.T
    X = np.stack([c1 ** 2, c0 ** 2, c0 * c1, c1, c0, np.ones(len(DESIGN_DEG))], 1)
    states, coef = [], []
    for _ in range(n_fix):
        delivery = run.source.next()
        s0, s1 = delivery.joints_pre.as_array(), delivery.joints_post.as_array()
        pre, post = (np.tile([float(v) for v in listing_l2(*s, o)], (len(DESIGN_DEG), 1)) for s in (s0, s1))
        pre[:, 0] += c0
        post[:, 0] += c1
        r = rewards(run, frozen, delivery, commands(post, pre))
        states.append([*s0[:3], *s1[:3]])
        coef.append(np.linalg.lstsq(X, r, rcond=None)[0])
    run.source.close()
    return run, np.array(states), np.array(coef)


def directions(checkpoint: str, n_fix: int, seed: int = 0) -> None:
    _, states, coef = fixation_designs(checkpoint, n_fix)
    g = states[:, [0, 1, 3, 4]]
    A, C = coef[:, 0], coef[:, 2]
    rng = np.random.default_rng(seed)

    def top(i) -> str:
        if len(i) < 2:
            return "none"
        spread = np.std([summed_top(coef[j], g[j]) for j in (rng.choice(i, len(i)) for _ in range(500))])
        return f"{summed_top(coef[i], g[i]):+.3f} +- {spread:.3f}"

    every = np.arange(n_fix)
    print(f"{checkpoint}: {n_fix} fixations")
    print(f"  reward = A post^2 + B pre^2 + C pre post + ...: A {A.mean():.2e}, B {coef[:, 1].mean():.2e}, "
          f"-C/2 {-C.mean() / 2:.2e} (equal if it depends on the change alone)")
    print(f"  the rewards' top: f {top(every)} (bootstrap)")
    step = g[:, 2:] - g[:, :2]
    angle = np.degrees(np.arctan2(np.abs(step[:, 1]), np.abs(step[:, 0])))
    for lo, hi, label in ((0, 30, "horizontal"), (30, 60, "oblique"), (60, 91, "vertical")):
        i = every[(angle >= lo) & (angle < hi)]
        print(f"  {label:10s} saccades ({lo}-{min(hi, 90)} deg from the horizontal, {len(i)}): "
              f"their top f {top(i)}")
    amplitude = np.hypot(*step.T)
    for lo, hi in ((0, 10), (10, 20), (20, 30), (30, 90)):
        i = (amplitude >= lo) & (amplitude < hi)
        curvature = f"{-2 * A[i].mean():.2e} per deg^2" if i.any() else "none"
        print(f"  amplitude {lo}-{hi} deg ({i.sum()}): curvature of the reward in the change {curvature}")


def summed_top(coef: np.ndarray, gazes_deg: np.ndarray) -> float:
    """The f of Eq. 8 at which fixations' quadratic rewards sum to a top. ``coef`` (fixations, 5+):
    each fixation's reward A c1^2 + B c0^2 + C c0 c1 + D c1 + E c0 in its post- and pre-saccadic
    cycloversion shifts c1, c0 (deg) about Eq. 1; ``gazes_deg`` (fixations, 4): p0, t0, p1, t1.
    A change of f by df shifts each by df p t (deg)."""
    return balance(coef, gazes_deg, np.stack(pt_shifts(gazes_deg)[::-1], 1))


def pt_shifts(gazes_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p t (deg) at the pre- and post-saccadic gazes: the shift a unit change of f makes there."""
    return tuple(np.degrees(np.radians(gazes_deg[:, i]) * np.radians(gazes_deg[:, i + 1])) for i in (0, 2))


def balance(coef: np.ndarray, gazes_deg: np.ndarray, weights: np.ndarray) -> float:
    """The f at which the fixations' pulls on f cancel, each fixation's pull its reward's slopes
    (post, pre) at the shifts of that f, weighted by ``weights`` (fixations, 2: post, pre). With
    the shifts' own p t as weights, the gradient of the summed reward: ``summed_top``."""
    pull, stiffness = _pulls(coef, gazes_deg, weights)
    return float(-0.5 - pull.sum() / stiffness.sum())


def _pulls(coef: np.ndarray, gazes_deg: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each fixation's weighted pull on f at Listing's law and its stiffness (the pull's change
    per unit of f)."""
    A, B, C, D, E = coef[:, :5].T
    q0, q1 = pt_shifts(gazes_deg)
    r1, r0 = weights.T
    return r1 * D + r0 * E, r1 * (2 * A * q1 + C * q0) + r0 * (2 * B * q0 + C * q1)


def learner_weights(f_row: np.ndarray, post_grads: np.ndarray, pre_grads: np.ndarray,
                    metric: np.ndarray | None) -> np.ndarray:
    """How much one fixation's update moves the policy's f per unit of its fitted slope at the
    post- and pre-saccadic state (fixations, 2): the update of least norm (``metric`` None:
    Euclidean, ``estimator=fixation``; else the metric's, as ``fixation_fisher``) that makes
    those slopes' change, projected on f. ``f_row``: f's sensitivity to each parameter; the
    grads: d mu / d theta at each fixation's states."""
    inverse = np.eye(len(f_row)) if metric is None else np.linalg.inv(metric)
    out = []
    for post, pre in zip(post_grads, pre_grads):
        G = np.stack([post, pre])
        out.append(f_row @ inverse @ G.T @ np.linalg.pinv(G @ inverse @ G.T))
    return np.array(out)


def balances(checkpoint: str, n_fix: int, seed: int = 0) -> None:
    from aec_events.checkpoint import read_checkpoint
    from aec_events.learner import ActorParams, NaturalActor, ridged, state_gradients
    from aec_events.metrics import evaluation_grid, fit_design
    _, states, coef = fixation_designs(checkpoint, n_fix)
    state = read_checkpoint(checkpoint)["actors"]["cycloversion"]
    actor = NaturalActor(ActorParams(**state["params"]))
    actor.load_state_dict(state)
    grid = evaluation_grid(11)
    f_of = np.linalg.pinv(fit_design(*np.radians(grid[:, :2]).T))[5] * np.pi / 180  # f of a torsion (deg)
    f_row = f_of @ state_gradients(actor.net, grid)
    post, pre = state_gradients(actor.net, states[:, 3:]), state_gradients(actor.net, states[:, :3])
    metric = ridged(post.T @ post / len(post), actor.params.fisher_damping)
    g = states[:, [0, 1, 3, 4]]
    q0, q1 = pt_shifts(g)
    weights = {"the reward (its gradient)": np.stack([q1, q0], 1),
               "the learner, Euclidean": learner_weights(f_row, post, pre, None),
               "the learner, Fisher metric": learner_weights(f_row, post, pre, metric)}
    step = g[:, 2:] - g[:, :2]
    angle = np.degrees(np.arctan2(np.abs(step[:, 1]), np.abs(step[:, 0])))
    classes = {"horizontal": angle < 30, "oblique": (angle >= 30) & (angle < 60), "vertical": angle >= 60}
    rng = np.random.default_rng(seed)
    every = np.arange(n_fix)
    print(f"{checkpoint}: {n_fix} fixations; the f where their pulls cancel (bootstrap sd), and the "
          f"share of the stiffness that horizontal / oblique / vertical saccades carry")
    for name, w in weights.items():
        spread = np.std([balance(coef[i], g[i], w[i]) for i in (rng.choice(every, n_fix) for _ in range(300))])
        stiffness = _pulls(coef, g, w)[1]
        shares = " / ".join(f"{stiffness[m].sum() / stiffness.sum():.2f}" for m in classes.values())
        print(f"  {name:27s} f {balance(coef, g, w):+.3f} +- {spread:.3f}; shares {shares}")


def _powers(g_rad: np.ndarray) -> np.ndarray:
    p, t = (g_rad / np.radians(20.0)).T
    return np.stack([p ** i * t ** j for i in range(DEGREE + 1) for j in range(DEGREE + 1 - i) if i + j], 1)


def compromise(states_deg: np.ndarray) -> tuple[float, dict]:
    """(RMSE in deg from Listing's law, Eq. 8's fit) of the torsion whose change over each pair
    of successive gazes best meets Listing's change plus the minimal rotation's torsion."""
    g = np.radians(states_deg[:, :2])
    asked = np.radians(second_order_torsion(states_deg[:-1, :2], states_deg[1:, :2]))
    A = _powers(g[1:]) - _powers(g[:-1])
    coef = np.linalg.solve(A.T @ A + 1e-6 * len(A) * np.eye(A.shape[1]), A.T @ asked)
    axis_p, axis_t = np.radians(np.linspace(*PAN_RANGE, 41)), np.radians(np.linspace(*TILT_RANGE, 41))
    P, T = (x.ravel() for x in np.meshgrid(axis_p, axis_t, indexing="ij"))
    extra = _powers(np.stack([P, T], 1)) @ coef
    fit = quadratic_fit(P, T, -P * T / 2 + extra)
    return float(np.degrees(np.sqrt(np.mean(extra ** 2)))), fit


def _autocorrelation(x: np.ndarray) -> float:
    x = x - x.mean()
    return float((x[:-1] * x[1:]).mean() / x.var())


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] not in ("probe", "compromise", "directions", "balance"):
        sys.exit(__doc__)
    if sys.argv[1] in ("probe", "directions", "balance"):
        command = {"probe": probe, "directions": directions, "balance": balances}[sys.argv[1]]
        command(sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 200)
        return
    for path in sys.argv[2:]:
        states = torch.load(path, weights_only=False)["visited_states"].numpy().astype(float)
        steps = np.diff(states[:, :2], axis=0)
        print(f"{path}: {len(states)} fixations; steps sd pan {steps[:, 0].std():.1f} tilt "
              f"{steps[:, 1].std():.1f} deg, autocorrelation pan {_autocorrelation(states[:, 0]):+.2f} "
              f"tilt {_autocorrelation(states[:, 1]):+.2f}")
        for label, part in (("last quarter", states[-len(states) // 4:]), ("all", states)):
            error, fit = compromise(part)
            print(f"  compromise over {label}: {error:.2f} deg from Listing's law, "
                  + " ".join(f"{k} {v:+.3f}" for k, v in fit.items() if k != "a"))


if __name__ == "__main__":
    main()
