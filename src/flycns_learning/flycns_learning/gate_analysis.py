"""What a policy's send gates do, step by step: when they send, how stale the receivers' caches get,
and how much of each send decision the router makes rather than the coin (issue 12, item 3).

`record` runs a policy folder through the in-process evaluator (flycns_sim.evaluation.evaluate
driving flycns_sim.policy_controller.PolicyController, the agents the ROS nodes run) with each
direction's GateSpec wrapped in a `RecordingGate`, which decides exactly as the spec does and keeps
the router logit, p_eff and send of every decision. After each step `GateProbe` reads the
receivers' cache ages from the agents; the foot contacts come from the trajectory's poses through
the env's own contact sensors (flycns_sim.bag_episode.foot_contacts).

Everything else is pure functions of the recorded arrays, laid out (R resets, T steps, 2 directions
as flycns_bridge.bus_spec.Direction, 4 limbs), and three figures.
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass, field, replace

import numpy as np

from flycns_bridge.bus_spec import BITS_PER_PACKET, LIMB_NAMES, NUM_LIMBS, Direction
from flycns_bridge.gating import GateMode, GateSpec, periodic_send
from flycns_bridge.message_cache import AGE_CAP
from flycns_bridge.policy import PolicyFolder
from flycns_sim import metrics
from flycns_sim.bag_episode import foot_contacts, receiver_ages, send_rate_by_phase

CAP = int(AGE_CAP)
FIELDS = ("logit", "p", "sent", "age")  # what GateProbe keeps per step, reset, direction and limb
SATURATED = 0.05  # p below this, or above 1 minus it, counts as a saturated router
FALL_WINDOW = 20  # steps before a fall whose ages are compared with the same steps of resets that walked on
SINCE_TOUCHDOWN_MAX = 40  # steps since touchdown beyond this are pooled (a foot standing still)
COMMAND_LAGS = np.arange(-5, 21)  # steps around a command change
LOGIT_EDGES = np.linspace(-12.0, 6.0, 37)  # p from 6e-6 to 0.9975; the end bins take the rest


# ------------------------------------------------------------------ recording


@dataclass
class RecordingGate:
    """A GateSpec that also keeps what it decided: {(episode, step): (3, 4) rows logit, p, sent}."""

    spec: GateSpec
    fixed_logit: np.ndarray | None = None  # (4,) a coin per limb: decided on instead of the router's logit
    decisions: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)

    @property
    def keeps_credit(self) -> bool:
        return self.spec.keeps_credit

    def decide(self, logit: np.ndarray, episode: int, step: int, limbs: np.ndarray,
               direction: Direction, credit: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        used = logit if self.fixed_logit is None else self.fixed_logit[np.asarray(limbs)].reshape(np.shape(logit))
        g, p = self.spec.decide(used, episode, step, limbs, direction, credit)
        row = self.decisions.setdefault((episode, step), np.full((3, NUM_LIMBS), np.nan))
        row[:, np.asarray(limbs)] = np.asarray(logit, np.float64).reshape(-1), p, g
        return g, p


class GateProbe:
    """The evaluator's PolicyController with recording gates, plus the receivers' ages after each step."""

    def __init__(self, policy: PolicyFolder, fixed_logits: np.ndarray | None = None) -> None:
        from flycns_sim.policy_controller import PolicyController

        fixed = (None, None) if fixed_logits is None else fixed_logits
        self.gates = (RecordingGate(policy.gate_up, fixed[0]), RecordingGate(policy.gate_down, fixed[1]))
        self.controller = PolicyController(replace(policy, gate_up=self.gates[0], gate_down=self.gates[1]))
        self.steps: list[np.ndarray] = []  # per step (R, 4 FIELDS, 2, 4)

    def reset(self, episode_ids: np.ndarray) -> None:
        self.episode_ids = np.asarray(episode_ids, np.int64).copy()
        for gate in self.gates:
            gate.decisions.clear()
        self.steps = []
        self.controller.reset(self.episode_ids)

    def __call__(self, obs: dict, step: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        out = self.controller(obs, step)
        row = np.empty((len(self.episode_ids), len(FIELDS), len(Direction), NUM_LIMBS))
        for r, episode in enumerate(self.episode_ids):
            limbs, coordinator = self.controller.resets[r]
            for d, gate in enumerate(self.gates):
                row[r, :3, d] = gate.decisions.pop((int(episode), step))
            # after this step's cache updates: the ages coordinate() and act() were given
            row[r, 3, Direction.ASCENDING] = coordinator.up_age[0]
            row[r, 3, Direction.DESCENDING] = [limb.down_age[0] for limb in limbs]
        self.steps.append(row)
        return out


@dataclass
class GateRecording:
    """One policy's evaluation, per step. logit, p, sent, age: (R, T, 2, 4); contact (R, T, 4) at the
    observation each step's gates decided on; command (R, T, 3); failed (R, T); score (R,) S.
    `gates` says which gates decided (see `record`)."""

    policy: str
    gates: str
    mode: str
    seed: int
    logit: np.ndarray
    p: np.ndarray
    sent: np.ndarray
    age: np.ndarray
    contact: np.ndarray
    command: np.ndarray
    failed: np.ndarray
    score: np.ndarray

    @property
    def alive(self) -> np.ndarray:
        return metrics.alive_mask(self.failed)


def with_gates(policy: PolicyFolder, mode: GateMode, rates: tuple[float, float]) -> PolicyFolder:
    """The policy with both directions' gates in `mode` at these (up, down) rates (PERIODIC's schedule)."""
    up, down = (replace(spec, mode=mode, rate=rate, p_min=0.0)
                for spec, rate in zip((policy.gate_up, policy.gate_down), rates))
    return replace(policy, gate_up=up, gate_down=down)


def other_timing(policy: PolicyFolder, coin: tuple[float, ...] | None = None,
                 schedule: tuple[float, float] | None = None) -> tuple[PolicyFolder, str, np.ndarray | None]:
    """The policy with its gates replaced, a description of them, and the coin's fixed logits (2, 4).

    `coin` sends each packet with a fixed probability whatever the router says, given per direction
    (up, down) or per channel (up FR..RL, down FR..RL); `schedule` is PERIODIC's fixed schedule at
    (up, down) rates. Neither: the policy's own gates."""
    if schedule is not None:
        return with_gates(policy, GateMode.PERIODIC, schedule), f"schedule {schedule[0]:g}/{schedule[1]:g}", None
    if coin is None:
        return policy, policy.gate_up.mode.value, None
    rates = np.broadcast_to(np.asarray(coin, np.float64).reshape(len(Direction), -1), (len(Direction), NUM_LIMBS))
    shown = "/".join(",".join(f"{q:g}" for q in (row if len(set(row)) > 1 else row[:1])) for row in rates)
    # STOCHASTIC draws u < p on the fixed logits; with_gates' rate only matters to PERIODIC
    return with_gates(policy, GateMode.STOCHASTIC, (1.0, 1.0)), f"coin {shown}", np.log(rates / (1.0 - rates))


def record(policy_dir: str | pathlib.Path, mode: str = "official", num_resets: int = 16, steps: int = 1000,
           seed: int = 100, gate_mode: str | None = None, coin: tuple[float, ...] | None = None,
           schedule: tuple[float, float] | None = None) -> GateRecording:
    """Evaluate the policy (observation noise on, as every table score) and keep what its gates did:
    the manifest's gates, `gate_mode`'s, or the same heads under other timing (`other_timing`)."""
    from flycns_sim.evaluation import evaluate

    from .evaluator import load_controller

    policy, gates, fixed = other_timing(load_controller(policy_dir, gate_mode).policy, coin, schedule)
    probe = GateProbe(policy, fixed)
    result = evaluate(probe, mode=mode, num_resets=num_resets, steps=steps, seed=seed)
    logit, p, sent, age = np.moveaxis(np.stack(probe.steps, axis=1), 2, 0)
    traj = result.trajectory
    return GateRecording(policy=str(policy_dir), gates=gates, mode=mode, seed=seed, logit=logit, p=p,
                         sent=sent > 0.5, age=age, contact=observed_contacts(traj["qpos"]), command=traj["command"],
                         failed=traj["failed"], score=result.per_reset["S"])


def observed_contacts(qpos: np.ndarray) -> np.ndarray:
    """(R, T, nq) poses after each step -> (R, T, 4) foot contacts in the observation of each step,
    by the env's own contact sensors (flycns_sim.bag_episode.foot_contacts)."""
    from flycns_sim.config import Go1EnvConfig
    from flycns_sim.robot_model import build_model

    model = build_model(Go1EnvConfig())
    after = np.stack([foot_contacts(model, q) for q in qpos])
    # Step t's gates decide on the pose after step t - 1; at the reset pose the env itself reports
    # no contact (its privileged observation starts from False), so step 0 does too.
    return np.concatenate([np.zeros_like(after[:, :1]), after[:, :-1]], axis=1)


# ------------------------------------------------------------------ pure functions


def touchdowns(contact: np.ndarray) -> np.ndarray:
    """(..., T) bool contact -> True at the first step of each stance (not at step 0: no swing seen)."""
    out = np.zeros_like(contact, dtype=bool)
    out[..., 1:] = contact[..., 1:] & ~contact[..., :-1]
    return out


def steps_since(events: np.ndarray) -> np.ndarray:
    """(..., T) bool -> steps since the latest event at or before each step; -1 before the first."""
    t = np.arange(events.shape[-1])
    last = np.maximum.accumulate(np.where(events, t, -1), axis=-1)
    return np.where(last >= 0, t - last, -1)


def fall_steps(failed: np.ndarray) -> np.ndarray:
    """(R, T) -> (R,) the step each reset fell at, -1 where it never did."""
    return np.where(failed.any(axis=-1), np.argmax(failed, axis=-1), -1)


def fall_windows(falls: np.ndarray, steps: int, window: int = FALL_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """Weights (R, T): `pre` 1 on the `window` steps before each fall; `matched` on the same steps of
    every reset that never fell, once per fall (so both weigh each fall's window alike)."""
    pre = np.zeros((len(falls), steps))
    matched = np.zeros((len(falls), steps))
    walked = falls < 0
    for r, f in enumerate(falls):
        if f >= 0:
            pre[r, max(0, f - window):f] = 1.0
            matched[walked, max(0, f - window):f] += 1.0
    return pre, matched


def weighted_mean(values: np.ndarray, weights: np.ndarray) -> float:
    """Mean of values (R, T, ...) with weights (R, T) broadcast over the trailing axes; NaN if none."""
    w = np.broadcast_to(weights.reshape(weights.shape + (1,) * (values.ndim - weights.ndim)), values.shape)
    total = w.sum()
    return float((values * w).sum() / total) if total > 0 else float("nan")


def age_pmf(age: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Distribution of ages (R, T, ...) over 0..AGE_CAP, steps weighted by (R, T); zeros if no weight."""
    w = np.broadcast_to(weights.reshape(weights.shape + (1,) * (age.ndim - weights.ndim)), age.shape)
    counts = np.bincount(np.clip(age, 0, CAP).astype(int).ravel(), weights=w.ravel(), minlength=CAP + 1)
    total = counts.sum()
    return counts / total if total > 0 else counts


def bernoulli_age_pmf(rate: float) -> np.ndarray:
    """Stationary receiver ages when a channel sends each step independently with probability `rate`
    (the cache rule of message_cache: 0 on a send, else one more, capped at AGE_CAP)."""
    k = np.arange(CAP + 1)
    pmf = rate * (1.0 - rate) ** k
    pmf[CAP] = (1.0 - rate) ** CAP
    return pmf


def schedule_age_pmf(rate: float, direction: int, limb: int, steps: int = 1000) -> np.ndarray:
    """Receiver ages under PERIODIC's fixed schedule (gating.periodic_send) at `rate` for one channel."""
    sent = periodic_send(np.arange(steps), limb, direction, rate)
    return age_pmf(receiver_ages(sent[:, None])[:, 0], np.ones(steps))


def pmf_mean(pmf: np.ndarray) -> float:
    return float(np.dot(np.arange(len(pmf)), pmf))


def router_share(p: np.ndarray, valid: np.ndarray) -> float:
    """The share of a send decision's variance that the router's p explains:
    var(p) / var(g), with var(g) = var(p) + E[p (1 - p)] for g ~ Bernoulli(p).
    0: p is constant, the coin alone times the packets; 1: p is 0 or 1, the router alone does."""
    x = p[valid]
    between, within = x.var(), np.mean(x * (1.0 - x))
    return float(between / (between + within)) if between + within > 0 else float("nan")


def correlation_ratio(values: np.ndarray, groups: np.ndarray, valid: np.ndarray) -> float:
    """eta^2: the share of the variance of `values` that the means of its `groups` explain."""
    x, g = values[valid], groups[valid]
    if x.size == 0 or x.var() == 0:
        return float("nan")
    _, index, counts = np.unique(g, return_inverse=True, return_counts=True)
    means = np.bincount(index, weights=x) / counts
    return float(np.sum(counts * (means - x.mean()) ** 2) / (x.size * x.var()))


def group_means(values: np.ndarray, groups: np.ndarray, valid: np.ndarray, num_groups: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Mean of `values` for each integer group 0..num_groups-1 over valid steps (NaN where empty), counts."""
    keep = valid & (groups >= 0) & (groups < num_groups)
    counts = np.bincount(groups[keep], minlength=num_groups)
    sums = np.bincount(groups[keep], weights=values[keep], minlength=num_groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / counts, np.nan), counts


def event_triggered_mean(values: np.ndarray, events: np.ndarray, lags: np.ndarray, valid: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Mean of values (R, T) at each lag (steps after an event; negative: before) over events (R, T),
    counting only valid steps; and how many (event, lag) pairs each mean has."""
    means, counts = np.full(len(lags), np.nan), np.zeros(len(lags), dtype=int)
    r, t = np.nonzero(events)
    for k, lag in enumerate(lags):
        s = t + lag
        inside = (s >= 0) & (s < values.shape[1])
        ok = valid[r[inside], s[inside]]
        counts[k] = ok.sum()
        if counts[k]:
            means[k] = values[r[inside], s[inside]][ok].mean()
    return means, counts


def command_changes(command: np.ndarray) -> np.ndarray:
    """(R, T, 3) -> (R, T) True at the steps whose command differs from the step before."""
    out = np.zeros(command.shape[:2], dtype=bool)
    out[:, 1:] = np.any(command[:, 1:] != command[:, :-1], axis=-1)
    return out


def relay_age(age_up: np.ndarray, age_down: np.ndarray) -> np.ndarray:
    """How old limb j's state is in what limb i last heard from the coordinator: (R, T, 4) each ->
    (R, T, 4 receivers i, 4 sources j) = age_down[t, i] + age_up[t - age_down[t, i], j], the
    descending packet's own age plus the age of the coordinator's cache of limb j when it left.
    NaN where limb i has no descending packet younger than AGE_CAP (its send step is unknown)."""
    steps = age_down.shape[1]
    sent_at = np.arange(steps)[None, :, None] - age_down.astype(int)
    known = (age_down < AGE_CAP) & (sent_at >= 0)
    source = age_up[np.arange(len(age_up))[:, None, None], np.clip(sent_at, 0, steps - 1)]
    return np.where(known[..., None], age_down[..., None] + source, np.nan)


# ------------------------------------------------------------------ summaries


def steps_since_touchdown(contact: np.ndarray) -> np.ndarray:
    """(R, T, 4) contact -> (R, T, 4) steps since each foot's touchdown, at most SINCE_TOUCHDOWN_MAX."""
    per_foot = np.moveaxis(contact, -1, -2)  # time last, as touchdowns and steps_since take it
    return np.moveaxis(np.minimum(steps_since(touchdowns(per_foot)), SINCE_TOUCHDOWN_MAX), -1, -2)


def channel_stats(rec: GateRecording) -> dict:
    """Per direction and limb: send rate, p (mean, sd, saturation, share of the timing, gait
    modulation), and receiver ages against a coin and a fixed schedule at the same rate."""
    alive = rec.alive
    since = steps_since_touchdown(rec.contact)
    out: dict = {}
    for d, i in ((d, i) for d in Direction for i in range(NUM_LIMBS)):
        p, sent, age = rec.p[:, :, d, i], rec.sent[:, :, d, i], rec.age[:, :, d, i]
        rate = float(sent[alive].mean())
        walking = alive & (since[:, :, i] >= 0)
        out.setdefault(d.name.lower(), {})[LIMB_NAMES[i]] = dict(
            send_rate=rate, p_mean=float(p[alive].mean()), p_sd=float(p[alive].std()),
            p_saturated_low=float(np.mean(p[alive] < SATURATED)),
            p_saturated_high=float(np.mean(p[alive] > 1.0 - SATURATED)),
            p_at_least_half=float(np.mean(p[alive] >= 0.5)),
            router_share=router_share(p, alive),
            p_explained_by_steps_since_touchdown=correlation_ratio(p, since[:, :, i], walking),
            age_mean=float(age[alive].mean()), age_at_cap=float(np.mean(age[alive] >= AGE_CAP)),
            age_mean_if_coin=pmf_mean(bernoulli_age_pmf(rate)),
            age_mean_if_schedule=pmf_mean(schedule_age_pmf(rate, d, i, rec.p.shape[1])),
        )
    return out


def stance_swing_rates(rec: GateRecording) -> dict:
    """Each channel's send rate while its own foot is in stance and in swing (surviving steps)."""
    alive = rec.alive
    sent = rec.sent.reshape(rec.sent.shape[:2] + (-1,))[alive]  # (N, 8) up FR..RL, down FR..RL
    return send_rate_by_phase(sent, rec.contact[alive])


def age_stats(rec: GateRecording, window: int = FALL_WINDOW) -> dict:
    """Per direction: age distribution over surviving steps, and before each fall against the same
    steps of the resets that never fell; the same for p, sends and the relayed (limb-to-limb) age."""
    alive = rec.alive.astype(float)
    falls = fall_steps(rec.failed)
    pre, matched = fall_windows(falls, rec.failed.shape[1], window)
    relay = relay_age(rec.age[:, :, Direction.ASCENDING], rec.age[:, :, Direction.DESCENDING])
    others = ~np.eye(NUM_LIMBS, dtype=bool)  # limb i's own state reaches it locally
    relay_others = relay[..., others]  # (R, T, 12)
    known = ~np.isnan(relay_others)
    out = dict(falls=int((falls >= 0).sum()), resets=len(falls), fall_steps=[int(f) for f in falls if f >= 0],
               window=window, directions={})
    for d in Direction:
        age, p, sent = rec.age[:, :, d], rec.p[:, :, d], rec.sent[:, :, d]
        stats = {name: dict(age_pmf=age_pmf(age, w).round(5).tolist(), age_mean=weighted_mean(age, w),
                            p_mean=weighted_mean(p, w), send_rate=weighted_mean(sent.astype(float), w))
                 for name, w in (("alive", alive), ("before_fall", pre), ("matched", matched))}
        rates = sent[alive > 0].mean(axis=0)  # (4,) each channel's own rate
        for name, pmfs in (("if_coin", [bernoulli_age_pmf(q) for q in rates]),
                           ("if_schedule", [schedule_age_pmf(q, d, i, age.shape[1]) for i, q in enumerate(rates)])):
            pmf = np.mean(pmfs, axis=0)  # the direction's four channels pooled, as the measured pmf is
            stats[name] = dict(age_pmf=pmf.round(5).tolist(), age_mean=pmf_mean(pmf))
        out["directions"][d.name.lower()] = stats
    out["relay"] = {name: dict(mean=_nan_weighted_mean(relay_others, w),
                               unknown=1.0 - weighted_mean(known.astype(float), w))
                    for name, w in (("alive", alive), ("before_fall", pre), ("matched", matched))}
    return out


def _nan_weighted_mean(values: np.ndarray, weights: np.ndarray) -> float:
    w = np.broadcast_to(weights[..., None], values.shape) * ~np.isnan(values)
    return float(np.nansum(values * w) / w.sum()) if w.sum() > 0 else float("nan")


def gait_curves(rec: GateRecording) -> dict:
    """Per direction and limb, against steps since that limb's foot touched down (0..SINCE_TOUCHDOWN_MAX,
    the last pooling all longer): mean p, send rate, the fraction of those steps in stance, and counts."""
    alive, since = rec.alive, steps_since_touchdown(rec.contact)
    out: dict = dict(steps_since_touchdown=list(range(SINCE_TOUCHDOWN_MAX + 1)))
    for d, i in ((d, i) for d in Direction for i in range(NUM_LIMBS)):
        groups = since[:, :, i]
        curves = {name: group_means(values.astype(float), groups, alive, SINCE_TOUCHDOWN_MAX + 1)
                  for name, values in (("p", rec.p[:, :, d, i]), ("send_rate", rec.sent[:, :, d, i]),
                                       ("stance", rec.contact[:, :, i]))}
        out.setdefault(d.name.lower(), {})[LIMB_NAMES[i]] = dict(
            {name: np.round(means, 4).tolist() for name, (means, _) in curves.items()},
            count=curves["p"][1].tolist())
    return out


def logit_histograms(rec: GateRecording, edges: np.ndarray = LOGIT_EDGES) -> dict:
    """Per direction and limb, counts of the router logits over surviving steps in `edges` (the end
    bins take everything beyond them)."""
    alive = rec.alive
    out: dict = dict(edges=edges.tolist())
    for d, i in ((d, i) for d in Direction for i in range(NUM_LIMBS)):
        logits = np.clip(rec.logit[:, :, d, i][alive], edges[0], edges[-1])
        out.setdefault(d.name.lower(), {})[LIMB_NAMES[i]] = np.histogram(logits, edges)[0].tolist()
    return out


def command_response(rec: GateRecording) -> dict:
    """Mean p of each direction (over limbs) at steps around a command change, and the baseline."""
    events, alive = command_changes(rec.command), rec.alive
    out = dict(lags=COMMAND_LAGS.tolist(), events=int(events.sum()))
    for d in Direction:
        p = rec.p[:, :, d].mean(axis=-1)
        means, _ = event_triggered_mean(p, events, COMMAND_LAGS, alive)
        out[d.name.lower()] = dict(p=np.round(means, 4).tolist(), baseline=float(p[alive].mean()))
    return out


def summarize(rec: GateRecording) -> dict:
    """Everything the JSON holds: settings, scores, per-channel statistics, ages, gait and commands."""
    alive = rec.alive
    # as the evaluator reports bits: each reset's mean over its surviving steps, then the mean of resets
    bits = BITS_PER_PACKET * (rec.sent.sum(-1) * alive[..., None]).sum(1) / alive.sum(1)[:, None]  # (R, 2)
    return dict(
        policy=rec.policy, gates=rec.gates, mode=rec.mode, seed=rec.seed,
        resets=int(rec.failed.shape[0]), steps=int(rec.failed.shape[1]), S=float(rec.score.mean()),
        bits_up=float(bits[:, Direction.ASCENDING].mean()), bits_down=float(bits[:, Direction.DESCENDING].mean()),
        channels=channel_stats(rec), stance_swing=stance_swing_rates(rec), gait=gait_curves(rec),
        ages=age_stats(rec), logits=logit_histograms(rec), command_response=command_response(rec),
    )


def plain(value):
    """summarize's dict as strict JSON takes it: NaN (a statistic over no steps) becomes None."""
    if isinstance(value, dict):
        return {key: plain(v) for key, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return None if isinstance(value, float) and np.isnan(value) else value


# ------------------------------------------------------------------ figures (from summarize's dict)

MIN_GROUP_STEPS = 20  # a steps-since-touchdown point drawn only with at least this many steps behind it


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: the analysis runs headless
    import matplotlib.pyplot as plt

    return plt


def _title(stats: dict) -> str:
    return (f"{pathlib.Path(stats['policy']).name}, {stats['gates']} gates, {stats['mode']} seed {stats['seed']} "
            f"x {stats['resets']}: S {stats['S']:.3f}, bits/step {stats['bits_up']:.0f} up / "
            f"{stats['bits_down']:.0f} down")


def _save(fig, path: str | pathlib.Path) -> pathlib.Path:
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=80)
    _pyplot().close(fig)
    return path


def plot_gait(stats: dict, path: str | pathlib.Path) -> pathlib.Path:
    """Mean p (lines) and send rate (dots) of each channel against steps since its foot touched down."""
    plt = _pyplot()
    gait = stats["gait"]
    x = np.array(gait["steps_since_touchdown"])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharey=True)
    for ax, d in zip(axes, Direction):
        stance = []
        for i, leg in enumerate(LIMB_NAMES):
            c = gait[d.name.lower()][leg]
            ok = np.array(c["count"]) >= MIN_GROUP_STEPS
            ax.plot(x[ok], np.array(c["p"], float)[ok], color=f"C{i}", label=f"{leg} p")
            ax.plot(x[ok], np.array(c["send_rate"], float)[ok], ".", color=f"C{i}", ms=4)
            stance.append(np.where(ok, np.array(c["stance"], float), np.nan))
        shown = ~np.all(np.isnan(stance), axis=0)
        ax.fill_between(x[shown], 0, np.nanmean(np.array(stance)[:, shown], axis=0), color="0.85", zorder=0,
                        label="in stance (mean of feet)")
        ax.set_xlabel("steps since this limb's foot touched down (50 per s)")
        ax.set_title(f"{d.name.lower()}: p (lines), sent (dots)", fontsize=9)
    axes[0].set_ylabel("send probability / rate")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(_title(stats), fontsize=9)
    return _save(fig, path)


def plot_ages(stats: dict, path: str | pathlib.Path) -> pathlib.Path:
    """Receiver age distributions: measured, a coin and a fixed schedule at the same rates, and the
    steps before falls against the same steps of the resets that walked on."""
    plt = _pyplot()
    ages = stats["ages"]
    k = np.arange(CAP + 1)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    where = {Direction.ASCENDING: "at the coordinator", Direction.DESCENDING: "at the limb"}
    for ax, d in zip(axes, Direction):
        a = ages["directions"][d.name.lower()]
        ax.bar(k, a["alive"]["age_pmf"], color="0.7", label=f"measured (mean {a['alive']['age_mean']:.2f})")
        ax.plot(k, a["if_coin"]["age_pmf"], "k-", lw=1, label=f"coin, same rates ({a['if_coin']['age_mean']:.2f})")
        ax.plot(k, a["if_schedule"]["age_pmf"], "g--", lw=1,
                label=f"fixed schedule, same rates ({a['if_schedule']['age_mean']:.2f})")
        if ages["falls"]:
            ax.step(k, a["before_fall"]["age_pmf"], "r-", where="mid", lw=1,
                    label=f"{ages['window']} steps before a fall ({a['before_fall']['age_mean']:.2f})")
            ax.step(k, a["matched"]["age_pmf"], "b-", where="mid", lw=1,
                    label=f"same steps, resets that walked on ({a['matched']['age_mean']:.2f})")
        ax.set_xlabel(f"age (steps since the last packet; {CAP} = {CAP} or more, or never)")
        ax.set_title(f"{d.name.lower()} age {where[d]}", fontsize=9)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("fraction of surviving steps")
    fig.suptitle(f"{_title(stats)}; falls {ages['falls']}/{ages['resets']}", fontsize=9)
    return _save(fig, path)


def plot_router(stats: dict, path: str | pathlib.Path) -> pathlib.Path:
    """Router logit histograms per channel, and mean p around command changes."""
    plt = _pyplot()
    logits, response = stats["logits"], stats["command_response"]
    edges = np.array(logits["edges"])
    centers = (edges[:-1] + edges[1:]) / 2
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    for ax, d in zip(axes, Direction):
        for i, leg in enumerate(LIMB_NAMES):
            counts = np.array(logits[d.name.lower()][leg], float)
            ax.step(centers, counts / max(counts.sum(), 1.0), where="mid", color=f"C{i}", label=leg)
        for x in (np.log(SATURATED / (1 - SATURATED)), 0.0, -np.log(SATURATED / (1 - SATURATED))):
            ax.axvline(x, color="0.6", lw=0.7, ls=":")
        ax.set_xlabel(f"router logit (dotted: p = {SATURATED}, 0.5, {1 - SATURATED}; ends pool the rest)")
        ax.set_title(f"{d.name.lower()} router logits", fontsize=9)
        ax.legend(fontsize=7)
    ax = axes[2]
    for d in Direction:
        r = response[d.name.lower()]
        ax.plot(response["lags"], r["p"], color=f"C{int(d) + 4}", label=f"{d.name.lower()} p (mean of limbs)")
        ax.axhline(r["baseline"], color=f"C{int(d) + 4}", ls="--", lw=0.8)
    ax.axvline(0, color="0.6", lw=0.7, ls=":")
    ax.set_xlabel(f"steps from a command change ({response['events']} changes)")
    ax.set_title("p around command changes (dashed: mean over all steps)", fontsize=9)
    ax.legend(fontsize=7)
    fig.suptitle(_title(stats), fontsize=9)
    return _save(fig, path)


FIGURES = dict(gait=plot_gait, ages=plot_ages, router=plot_router)
