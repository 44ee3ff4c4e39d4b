"""Configuration of the barrier/policy stage and the bundle (paper §III-B–E).

Same conventions as :mod:`lcbc_train.config`: dataclasses with a docstring per
field, validated on construction (a bad value raises ``ValueError`` naming the
dotted field), JSON round trip, ``section.field=value`` overrides. One preset
per environment (``safety_preset(env)``), used by the shipped bundles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .config import DEVICES, ENVS, _check_choice, _check_float, _check_int, _Config, _fail, apply_overrides


@dataclass
class SafetyDataConfig(_Config):
    """The data sets C, U, D of the barrier/policy stage, encoded once by the frozen encoder."""

    reference_episodes: int = 250
    """Reference-policy trajectories from random initial states in D (paper: about 250)."""
    reference_steps: int = 100
    """Transitions per reference trajectory."""
    random_episodes: int = 250
    """Random-action trajectories from D, added to D for L_syn and L_pi (they cover
    headings and speeds the reference never shows; the reference action is known
    for every state, so L_pi applies to them too)."""
    random_steps: int = 30
    """Transitions per random-action trajectory."""
    predicted_episodes: int = 2000
    """Random-action histories rolled out open loop through the frozen d (no
    gradient) for ``predicted_steps`` steps under their recorded actions; every
    predicted latent whose true state is in C or U joins that set for L_barrier,
    labelled by the true state it predicts. B then reads the world model's own
    outputs as it reads encoded frames (0 = off, the paper's data)."""
    predicted_reference_episodes: int = 1000
    """The same with reference-policy histories (they drive into U: predicted
    approaches to U get their true label)."""
    predicted_steps: int = 3
    """Open-loop horizon of those rollouts (1 = one-step predictions only)."""
    held_out_predicted_episodes: int = 300
    """Reference-policy histories (another seed) whose open-loop predictions score B
    on d's outputs, by horizon (metrics only)."""
    samples_per_set: int = 4000
    """Uniform samples of each of C, U and D (rendered, encoded) for L_barrier."""
    held_out_per_set: int = 2000
    """Separate held-out samples of C and U (another seed) for the classification metrics."""
    seed: int = 100
    """Seed of all the data above (trajectories seed, seed+1; samples seed+2..; held out seed+10..;
    predicted rollouts seed+20, seed+21; held-out predictions seed+22)."""

    def validate(self, path: str) -> None:
        for name in ("reference_episodes", "reference_steps", "samples_per_set", "held_out_per_set"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.random_episodes", self.random_episodes, 0)
        _check_int(f"{path}.random_steps", self.random_steps, 1)
        _check_int(f"{path}.predicted_episodes", self.predicted_episodes, 0)
        _check_int(f"{path}.predicted_reference_episodes", self.predicted_reference_episodes, 0)
        _check_int(f"{path}.held_out_predicted_episodes", self.held_out_predicted_episodes, 0)
        _check_int(f"{path}.predicted_steps", self.predicted_steps, 1, 64)
        _check_int(f"{path}.seed", self.seed, 0)


@dataclass
class MLPConfig(_Config):
    """A tanh MLP over (flattened normalised tokens, proprio features)."""

    hidden: int = 128
    """Width of each hidden layer."""
    layers: int = 2
    """Number of hidden (tanh) layers."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.hidden", self.hidden, 1)
        _check_int(f"{path}.layers", self.layers, 1)


@dataclass
class SafetyLossConfig(_Config):
    """Weights and margins of the paper's four losses (all means over their sets)."""

    xi1: float = 1.0
    """xi_1: weight of max(0, B + margin_c) on C (L_barrier)."""
    xi2: float = 1.0
    """xi_2: weight of max(0, margin_u - B) on U (L_barrier)."""
    margin_c: float = 0.1
    """Hinge margin on C (paper: 0); > 0 keeps held-out safe samples strictly below 0."""
    margin_u: float = 0.1
    """Hinge margin on U (paper: 0); > 0 keeps held-out unsafe samples strictly above 0."""
    alpha: float = 0.9
    """alpha of L_lie and of the monitor's condition B(next) <= alpha * B(now) (in (0, 1])."""
    w_lie: float = 1.0
    """Weight of L_lie (consecutive trajectory frames, by the label of the later one)."""
    w_syn: float = 1.0
    """Weight of L_syn = max(0, B(d(z, pi(z), p)) - B(z) + margin_syn) on D, through the frozen d."""
    margin_syn: float = 0.0
    """Margin of L_syn (paper: 0)."""
    w_pi: float = 1.0
    """Weight of L_pi = ||pi - pi_user||^2, on the action box normalised to [-1, 1]."""
    w_approach: float = 0.0
    """Weight of L_approach, our addition to the paper's losses (0 = the paper's
    four losses): on every training trajectory that enters U, over its last
    ``approach_steps`` transitions before the first U frame,
    max(0, B(z_i) - B(z_{i+1}) + margin_approach), with z_{i+1} both the encoded
    next frame and d's one-step prediction of it (recorded action), plus the
    directional pairs of ``escape_steps``. B must rise along paths that run into U
    while they are still in C, so that L_syn (and the monitor's condition) warn a
    turning distance ahead; the one-step conditions alone only see the narrow band
    between C and U (Dubins: 0.2 wide, the car needs about 0.5 to turn)."""
    approach_steps: int = 20
    """Transitions before the first U frame that L_approach covers."""
    margin_approach: float = 0.02
    """Rise of B per transition that L_approach asks for."""
    escape_steps: int = 20
    """L_approach's directional pairs (0 = none): at the last frame of every L_syn
    window where, of the two bounds of the action box held this many steps in the
    true dynamics, one keeps out of U and the other does not, B after the escaping
    bound must be lower by margin_approach than after the other (on d's predictions
    and on the true next frames). A B that only rises with closeness gives the
    one-step condition no say over the action (Dubins: the turn rate moves the
    heading, not the position, in one step)."""

    shield_steps: int = 0
    """Our addition to L_pi (0 = off: the paper's target, the reference action). With n > 0,
    wherever the reference controller, run closed loop for n steps of the true dynamics
    from a training state, enters U (or leaves C, ``shield_stay_in_c``), L_pi's target
    there is the action-box bound that escapes U instead (``shield_escape_steps``). The one-step conditions cannot teach
    pi to turn a turning distance ahead when C itself holds states from which U cannot
    be avoided (Dubins: 0.5 turning radius, 0.2 band); the simulator can, at training
    time. The policy still sees only frames and proprio."""
    shield_escape_steps: int = 20
    """Steps the escaping bound is held when the shielded target is chosen."""
    shield_stay_in_c: bool = False
    """The shield takes over as soon as the reference's rollout leaves C (the band
    between C and U included), not only when it enters U: the escape starts a little
    earlier, which leaves the imitating policy room for small errors."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.shield_steps", self.shield_steps, 0)
        _check_int(f"{path}.shield_escape_steps", self.shield_escape_steps, 1)
        if not isinstance(self.shield_stay_in_c, bool):
            _fail(f"{path}.shield_stay_in_c", "must be true or false")
        for name in ("xi1", "xi2", "w_lie", "w_syn", "w_pi", "w_approach"):
            _check_float(f"{path}.{name}", getattr(self, name), 0.0)
        _check_int(f"{path}.approach_steps", self.approach_steps, 1)
        _check_int(f"{path}.escape_steps", self.escape_steps, 0)
        for name in ("margin_c", "margin_u", "margin_syn", "margin_approach"):
            _check_float(f"{path}.{name}", getattr(self, name), 0.0)
        _check_float(f"{path}.alpha", self.alpha, 0.0, 1.0, lo_open=True)
        if self.xi1 <= 0 or self.xi2 <= 0:
            _fail(f"{path}.xi1", "xi1 and xi2 must be > 0")


@dataclass
class SafetyTrainConfig(_Config):
    """Optimisation and the two stopping rules (paper §III-E)."""

    max_steps: int = 4000
    """Hard cap on optimiser steps (policy phase included)."""
    batch_size: int = 256
    """Samples per set (C, U, lie pairs, D windows) per step."""
    lr: float = 1e-3
    """Adam learning rate (barrier and policy)."""
    eval_every: int = 50
    """Steps between convergence checks (and progress lines)."""
    barrier_patience: int = 8
    """The barrier stops when its loss (L_barrier + L_lie + L_syn + L_approach) has not improved
    by barrier_tol (relative) over this many checks; then only the policy trains."""
    barrier_tol: float = 0.02
    """Relative improvement of the barrier's smoothed loss that counts as progress."""
    barrier_min_steps: int = 500
    """The barrier trains at least this many steps."""
    policy_patience: int = 10
    """The policy stops when its loss (L_syn + L_pi) has not improved by policy_tol over this many checks."""
    policy_tol: float = 0.02
    """Relative improvement of the policy's smoothed loss that counts as progress."""
    grad_clip: float = 1.0
    """Global gradient-norm clip (0 = off)."""
    policy_lr_factor: float = 0.3
    """When the barrier stops, the policy's learning rate is multiplied by this (finer imitation)."""

    def validate(self, path: str) -> None:
        _check_float(f"{path}.policy_lr_factor", self.policy_lr_factor, 0.0, 1.0, lo_open=True)
        for name in ("max_steps", "batch_size", "eval_every", "barrier_patience", "policy_patience"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.barrier_min_steps", self.barrier_min_steps, 0)
        _check_float(f"{path}.lr", self.lr, 0.0, lo_open=True)
        _check_float(f"{path}.barrier_tol", self.barrier_tol, 0.0)
        _check_float(f"{path}.policy_tol", self.policy_tol, 0.0)
        _check_float(f"{path}.grad_clip", self.grad_clip, 0.0)


@dataclass
class SafetyDaggerConfig(_Config):
    """Our addition after the joint phase (0 rounds = off, the paper): the policy
    imitates its targets on the states its own closed loop visits (DAgger).

    Each round runs the current pi in the true simulator from ``episodes`` starts of
    the evaluation's kind (pendulum: D; Dubins: C with the straight line to the goal
    through the obstacle; other seeds than the evaluation's), frames rendered by
    lcbc and encoded, for ``steps`` steps; every state an episode visits in D
    before it enters U or reaches the goal joins L_pi's samples with its target
    (the shielded reference when ``loss.shield_steps`` > 0); then pi alone (B
    frozen) trains ``train_steps`` steps on L_syn + L_pi. Imitating on the reference's states alone
    leaves pi unseen states on its own paths, where small errors grow into U."""

    rounds: int = 0
    """Rounds (0 = off)."""
    episodes: int = 200
    """Closed-loop episodes per round."""
    steps: int = 120
    """Steps per episode."""
    train_steps: int = 400
    """Policy optimiser steps per round."""
    seed: int = 1000
    """Seed of the starts of round r: seed + r."""
    final_lr_factor: float = 1.0
    """The rounds' learning rate (train.lr x train.policy_lr_factor) falls geometrically
    to this fraction of itself by the last round (1 = constant): later rounds refine on
    a growing pool instead of chasing the newest states."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.rounds", self.rounds, 0)
        for name in ("episodes", "steps", "train_steps"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.seed", self.seed, 0)
        _check_float(f"{path}.final_lr_factor", self.final_lr_factor, 0.0, 1.0, lo_open=True)


@dataclass
class SafetyEvalConfig(_Config):
    """Closed-loop evaluation in the true simulator (frames rendered by lcbc, encoded by the bundle)."""

    episodes: int = 120
    """Closed-loop episodes (pendulum: starts drawn from D; Dubins: starts in C whose
    straight segment to the goal crosses the obstacle)."""
    steps: int = 200
    """Steps per episode (Dubins episodes end at the goal)."""
    settle_steps: int = 50
    """Pendulum: 'reached C and stayed' = in C for each of the last settle_steps states."""
    seed: int = 7
    """Seed of the initial states."""
    filtered: bool = True
    """Dubins: also run the same starts with lcbc.Monitor's filter in the loop (nominal = pi)."""
    nominal_episodes: int = 100
    """Pendulum: episodes from C per nominal (zero, random, adversarial, reference) run
    through the filter by ``lcbc.simulate`` (0 = skip)."""
    verify_grid: list[int] = field(default_factory=lambda: [21, 21])
    """Grid of the small lcbc.verify run recorded in the metrics (empty: skip)."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.episodes", self.episodes, 1)
        _check_int(f"{path}.steps", self.steps, 1)
        _check_int(f"{path}.settle_steps", self.settle_steps, 1)
        _check_int(f"{path}.nominal_episodes", self.nominal_episodes, 0)
        _check_int(f"{path}.seed", self.seed, 0)
        if not isinstance(self.filtered, bool):
            _fail(f"{path}.filtered", "must be true or false")
        if not isinstance(self.verify_grid, list) or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 2 for v in self.verify_grid):
            _fail(f"{path}.verify_grid", f"must be a list of integers >= 2, got {self.verify_grid!r}")


@dataclass
class CertifyConfig(_Config):
    """Stage ``certify`` (our addition to the paper, ARCHITECTURE.md "The certificate"):
    after the paper's joint phase, B is fine-tuned on **true** transitions, then d is
    fine-tuned for B-consistency, then the run-time margin epsilon is calibrated.

    1. B (pi and d frozen), counterexample-guided rounds: each round draws ``pool`` fresh
       states uniformly in D, keeps those with B <= ``band`` plus the previous rounds'
       counterexamples, steps them through the simulator under pi's action (rendered,
       encoded) and trains ``steps_per_round`` steps on the hinge
       max(0, B(x') - alpha B(x) + margin) over the pairs with B(x) <= ``band``, with
       L_barrier on C and U and max(0, B_0 - B) outside C (a falling B is penalised there, so
       the certified set shrinks rather than grows into U).
    2. d (B frozen): H-frame windows near {B <= 0} under candidate actions, latent and
       proprio loss plus ``dyn_w_barrier`` (B(d(h, a)) - B(enc(o')))^2.
    3. epsilon: split-conformal (1 - ``delta``) quantile of the one-sided residual
       B_true(next) - B_model(next) over ``calib_windows`` further windows inside
       {B <= 0}, candidates from the monitor's action grid (seeds disjoint from 1 and 2)."""

    enabled: bool = True
    """Run the stage (false: the bundle is the paper's, with no robust margin)."""
    alpha: float = 0.5
    """The certificate's alpha (the manifest's): B(next) <= alpha B(now). Any alpha in (0, 1)
    makes {B <= 0} invariant; a smaller one leaves more room for epsilon inside."""
    margin: float = 0.03
    """Margin gamma of the true Lie hinge."""
    rounds: int = 24
    """Counterexample rounds of step 1 (the learning rate falls geometrically to
    ``final_lr_factor`` x ``lr`` by the last one)."""
    final_lr_factor: float = 0.1
    """Learning rate of the last round of step 1, as a fraction of ``lr``."""
    pool: int = 40000
    """Fresh uniform states of D per round."""
    band: float = 0.05
    """States with B <= band join the round's pairs (and the hinge's mask)."""
    keep: int = 4000
    """Worst counterexamples carried into later rounds."""
    jitter: int = 6
    """Jittered copies of each state with B <= band (and each counterexample) per round:
    Gaussian, ``jitter_scale`` x the spread of those states per state dim. The boundary of
    {B <= 0} is where the condition is hardest and a uniform pool puts few states there."""
    jitter_scale: float = 0.1
    """Standard deviation of the jitter, as a fraction of the near states' spread."""
    steps_per_round: int = 400
    """B optimiser steps per round."""
    batch_size: int = 512
    """Pairs (and C, U, outside-C samples) per step."""
    lr: float = 3e-4
    """Adam learning rate of steps 1 and 2."""
    w_shrink: float = 10.0
    """Weight of max(0, B_0 - B) outside C."""
    w_class: float = 1.0
    """Weight of L_barrier (C and U, the barrier stage's margins)."""
    dyn_windows: int = 24000
    """Training windows of step 2."""
    dyn_steps: int = 1500
    """d optimiser steps of step 2 (0: d unchanged)."""
    dyn_batch: int = 128
    """Windows per d step."""
    dyn_w_barrier: float = 100.0
    """Weight of the B-consistency term."""
    dyn_band: float = 0.1
    """Windows whose current state has B <= dyn_band (near and inside the certified set)."""
    calib_windows: int = 20000
    """Calibration windows of step 3 (inside {B <= 0})."""
    delta: float = 0.001
    """Miscoverage of epsilon."""
    grid_points: int = 21
    """The monitor's candidate grid per action dim (calibration candidates)."""
    check_states: int = 100000
    """Held-out uniform states of D on which pi's true condition is counted before and
    after step 1 (metrics only; ``lcbc verify --samples`` is the judge)."""
    seed: int = 500
    """Seed of the stage's data: rounds seed + r, windows seed + 100, calibration seed + 200,
    held-out check seed + 300."""

    def validate(self, path: str) -> None:
        if not isinstance(self.enabled, bool):
            _fail(f"{path}.enabled", "must be true or false")
        _check_float(f"{path}.alpha", self.alpha, 0.0, 1.0, lo_open=True)
        _check_float(f"{path}.delta", self.delta, 0.0, 1.0, lo_open=True, hi_open=True)
        _check_float(f"{path}.final_lr_factor", self.final_lr_factor, 0.0, 1.0, lo_open=True)
        for name in ("margin", "band", "w_shrink", "w_class", "dyn_w_barrier", "dyn_band"):
            _check_float(f"{path}.{name}", getattr(self, name), 0.0)
        _check_float(f"{path}.lr", self.lr, 0.0, lo_open=True)
        _check_int(f"{path}.jitter", self.jitter, 0)
        _check_float(f"{path}.jitter_scale", self.jitter_scale, 0.0)
        for name in ("rounds", "pool", "keep", "steps_per_round", "batch_size", "dyn_windows", "dyn_batch",
                     "calib_windows", "grid_points", "check_states"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.dyn_steps", self.dyn_steps, 0)
        _check_int(f"{path}.seed", self.seed, 0)


@dataclass
class SafetyConfig(_Config):
    """The barrier/policy stage, the bundle and its evaluation."""

    env: str = "pendulum"
    """Environment id."""
    seed: int = 0
    """Seed of torch and numpy (weights, batches)."""
    threads: int = 1
    """torch intra-op CPU threads (0 = torch's default)."""
    device: str = "auto"
    """Where ``barrier-policy`` and ``certify`` train: ``cpu``, ``cuda`` or ``auto`` (CUDA when
    torch sees a device, else the CPU). ``bundle`` and ``evaluate-bundle`` always run on the CPU
    (ONNX export, onnxruntime); weights are saved from CPU copies. ``cuda`` without a CUDA device
    is an error (``lcbc-train``: exit code 2). Configs written before this field load as ``auto``."""
    data: SafetyDataConfig = field(default_factory=SafetyDataConfig)
    """C, U, D data."""
    barrier: MLPConfig = field(default_factory=MLPConfig)
    """Barrier B(z, p): tanh MLP, unbounded linear output."""
    policy: MLPConfig = field(default_factory=MLPConfig)
    """Policy pi(z, p): tanh MLP, sigmoid output scaled to the action box (see policy_overshoot)."""
    policy_overshoot: float = 0.05
    """The policy's sigmoid spans the action box widened by this fraction of its
    half-width on each side, then is clipped to the box: a plain sigmoid only
    approaches the bounds (its gradient vanishes there), so saturated reference
    actions (the clipped PD's ±6 N·m) would be missed by a little, which decides
    recoveries at the edge of the torque limit. 0 = the plain sigmoid."""
    loss: SafetyLossConfig = field(default_factory=SafetyLossConfig)
    """Loss weights, margins and alpha."""
    train: SafetyTrainConfig = field(default_factory=SafetyTrainConfig)
    """Optimiser and stopping rules."""
    dagger: SafetyDaggerConfig = field(default_factory=SafetyDaggerConfig)
    """The policy's closed-loop imitation rounds after the joint phase (off by default)."""
    certify: CertifyConfig = field(default_factory=CertifyConfig)
    """The certificate on true transitions, d for B-consistency, the calibrated margin."""
    eval: SafetyEvalConfig = field(default_factory=SafetyEvalConfig)
    """Closed-loop evaluation written into the manifest."""
    parity_batch: int = 4
    """Samples of each model's parity set in parity.json."""
    atol: float = 1e-4
    """Maximum torch/onnxruntime difference accepted at export (max abs)."""

    def validate(self, path: str) -> None:
        _check_choice(f"{path}.env", self.env, ENVS)
        _check_int(f"{path}.seed", self.seed, 0)
        _check_int(f"{path}.threads", self.threads, 0, 1024)
        _check_choice(f"{path}.device", self.device, DEVICES)
        _check_int(f"{path}.parity_batch", self.parity_batch, 1)
        _check_float(f"{path}.policy_overshoot", self.policy_overshoot, 0.0, 1.0)
        _check_float(f"{path}.atol", self.atol, 0.0, lo_open=True)


def safety_preset(env: str) -> SafetyConfig:
    """The configuration of the shipped bundle of ``env``."""
    _check_choice("env", env, ENVS)
    if env == "pendulum":
        return SafetyConfig(env=env, data=SafetyDataConfig(samples_per_set=8000))
    return SafetyConfig(env=env, data=SafetyDataConfig(reference_steps=60, random_episodes=400),
                        loss=SafetyLossConfig(w_syn=50.0, w_approach=50.0, shield_steps=20, shield_stay_in_c=True),
                        train=SafetyTrainConfig(max_steps=2000, policy_lr_factor=1.0),
                        dagger=SafetyDaggerConfig(rounds=10, final_lr_factor=0.3),
                        # Not yet for Dubins: its small encoder does not resolve the state at the
                        # scale of one step (ARCHITECTURE.md, "The certificate"), so B cannot be
                        # fine-tuned to the true one-step condition on it.
                        certify=CertifyConfig(enabled=False))


def apply_safety_overrides(cfg: SafetyConfig, overrides: list[str]) -> SafetyConfig:
    """Apply ``a.b=value`` overrides (lists as ``a.b=1,2``) and re-validate (``config.apply_overrides``)."""
    return apply_overrides(cfg, overrides)
