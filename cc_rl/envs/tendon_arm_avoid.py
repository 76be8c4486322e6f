"""Safe control of a tendon-driven continuum arm among moving spheres (Ataka et al. 2016), task v1.

## Description

A single constant-curvature segment (docs/model.md) is driven by three tendons. The agent commands
normalised tendon speeds; it never sees the arm's true state, only what the paper's pipeline sees:
the Extended Kalman Filter estimate fed by a noisy electromagnetic tracker at the tip, the whole body
estimated from that one sensor, and a tracker of the obstacles. The tip must reach a goal while the
TRUE body (a polyline of ``n_body_points`` backbone points with radius ``arm.body_radius_m``) stays
clear of the spheres. The true arm may differ from the model (``mismatch`` scenario). Everything
advances in :mod:`cc_rl.envs.core` (the same step as the batched VectorEnv).

Two ids: ``cc_rl/TendonArmAvoid-v1`` (the action is the command) and
``cc_rl/TendonArmAvoidResidual-v1`` (the action is a residual on a base planner, ``base_planner``:
a potential field, default ``"tuned"``, or a policy: the MPC, a saved model; a zero residual
reproduces the base exactly).

## Action Space

``Box(-1, 1, (3,), float32)``; finite values outside [-1, 1] are clipped, NaN/inf or a wrong shape
raise ``ValueError`` and leave the state untouched.

| index | name | unit | meaning |
|-------|------|------|---------|
| 0 | a1 | - | speed of tendon 1 (at 90°) as a fraction of ``arm.max_tendon_speed_m_s`` |
| 1 | a2 | - | tendon 2 (210°) |
| 2 | a3 | - | tendon 3 (330°) |

Residual variant: applied ``a = clip(base + residual_scale * clip(r, -1, 1), -1, 1)`` with ``base``
= the base planner on the current observation's EKF estimate, goal and tracked obstacles, divided by
the motor limit. The default ``residual_scale = 2`` gives the residual full authority: from any base
in [-1, 1]^3, ``r = (target - base) / 2`` applies any target action. Tendon speed
``u = a * max_tendon_speed_m_s``; each tendon stops at ``[tendon_min_m, tendon_max_m]``.

## Observation Space

``Box(low, high, (28 + 12 K [+ 3 residual],), float32)`` with ``K = max_obstacles``: 64 entries
(direct) or 67 (residual) with the default ``K = 3``. Every entry is of order 1 through the FIXED scale
below (no running statistics: the env is stationary and reproducible); values are clipped to the
bounds. Layout: :func:`cc_rl.envs.layout.obs_layout`; :func:`cc_rl.envs.layout.decode_observation`
turns an observation back into SI units.

| index | name | scale | bounds | meaning |
|-------|------|-------|--------|---------|
| 0-2 | q_hat | ``(q - c) / h`` | ±2 | EKF estimate of the tendon lengths; ``c``, ``h`` = centre and half-width of ``[tendon_min_m, tendon_max_m]`` (the limits map to ±1) |
| 3-5 | q_std_log | ``log10(std / 1 mm)`` | ±3 | standard deviation of the estimate (sqrt of the EKF covariance diagonal) |
| 6-8 | tip_reading | / 0.1 m | ±5 | latest tip tracker reading (zeros when missing, and at reset) |
| 9 | tip_reading_valid | - | [0, 1] | 1 if a reading arrived this step |
| 10-18 | psp_hat | / 0.1 m | ±5 | estimated points subjected to potential at ``xi = 1, 2/3, 1/3`` (tip first) |
| 19-21 | goal | / 0.1 m | ±5 | goal of the tip (base frame) |
| 22-24 | goal_error_hat | / 0.05 m | ±5 | goal minus the estimated tip |
| 25-(24+12K) | obstacles | see right | see right | per slot (12): tracked centre (3, / 0.1 m, ±5), tracked velocity (3, / 0.05 m/s, ±20), radius (1, / 0.01 m, [0, 50]), present flag (1), estimated clearance between the ESTIMATED body (11 points on the EKF estimate, nominal model) and the tracked sphere (1, / 0.05 m, [-1, 4]), unit vector from the closest estimated body point to the tracked centre (3); an empty slot is zeros with clearance 4 |
| next 3 | prev_action | - | ±1 | previous applied action |
| last 3 | base_action | - | ±1 | residual variant only: the base planner's action for this step |

No entry is computed from the hidden true state: the true tendon lengths, the true obstacle centres
and the model mismatch only enter through the sensor readings and the tracker (which adds the
episode's tracker noise).

## Rewards

Per step, on the TRUE arm (``task`` config), with ``e`` the true tip-to-goal distance and ``a`` the
applied action:

``r = -distance_weight min(e / distance_scale_m, 1) - goal_weight [e >= goal_tolerance_m]
- effort_weight mean(a²) - collision_penalty * collided``

(defaults 0.5, 0.1 m, 0.5, 10 mm, 0.05): the distance term leads the tip to the goal from afar, the
indicator pays for what success asks. Each step costs at most
``c_max = distance_weight + goal_weight + effort_weight`` (1.05). ``task.reward_mode``:

* ``"penalty"`` (default): a collision ends the episode and its step pays
  ``collision_penalty = (max_episode_steps + 1) * c_max`` (= 421.05 by default). Every collision-free
  episode returns at least ``-T c_max``, every collided one at most ``-(T + 1) c_max``: colliding
  never pays, whatever happened before (undiscounted returns).
* ``"constrained"``: collisions neither end the episode nor pay a penalty; ``info["cost"]`` (1.0 per
  colliding step) is the constraint signal, Safety-Gymnasium style.

## Starting State

Drawn by ``scenarios.sample_episode(self.np_random, ...)`` at ``reset(seed=...)``: true tendon lengths,
initial EKF estimate (``P0 = ekf.p0_m2 I``), goal, obstacle paths and every noise sample of the episode.
Every episode carries an avoidability certificate (``env.episode.certificate_q``, hidden truth): a
tendon configuration such that moving each tendon towards it at the motor limit, then holding it,
keeps the whole true body clear of every sphere for the whole episode.

## Episode End

* ``terminated``: the true body collides (clearance < 0) in ``"penalty"`` mode.
* ``truncated``: ``task.max_episode_steps`` steps (default 400 = 10 s at 40 Hz) and not terminated.
  The env truncates itself; the registered ids set no ``max_episode_steps`` (no second TimeLimit).
  Note: ``gymnasium.make(id, max_episode_steps=N)`` is consumed by gymnasium itself (it adds its own
  TimeLimit and does not reach the env); set the episode length with
  ``gymnasium.make(id, config={"task": {"max_episode_steps": N}})`` instead.

## Info

Single env: every value of a fixed numpy dtype: ``np.float64`` scalars (Python floats too), bools as
0-d ``bool`` arrays, float64 arrays (3,); the batched env: one array per key, one row per env.

| key | type | meaning |
|-----|------|---------|
| cost | float | 1.0 in collision this step, else 0.0 (safe-RL cost) |
| is_success | bool | no collision so far and true tip within ``task.goal_tolerance_m``; meaningful at the last step |
| clearance_m | float | min over obstacles of body-to-sphere distance (m); 1.0 when no obstacle is present |
| collided | bool | clearance < 0 this step |
| ever_collided | bool | a collision happened in this episode |
| tip_error_m | float | true tip to goal (m) |
| est_tendon_error_m | float | ``|q_hat - q_true|`` (m) |
| est_tip_error_m | float | estimated tip (model) to true tip (m) |
| applied_action | ndarray (3,) | applied action in [-1, 1] (``action`` before 2.0.0) |
| base_action, residual_action | ndarray (3,) | residual variant only: the base planner's action, the clipped residual |

## Scenarios

``scenario`` = one of :data:`cc_rl.scenarios.SCENARIOS` or a path to a YAML file:
``paper-tip`` (paper Fig. 6: sphere crossing near the tip), ``paper-body`` (Fig. 7: crossing mid-body),
``random`` (random start/goal, 1-3 spheres), ``transient`` (EKF far off while a sphere is near),
``mismatch`` (true d and length off by up to 10 %, 8 mm noise, missing readings, noisy tracker).
See :mod:`cc_rl.scenarios` and ``configs/scenarios/``.

## Arguments

``gymnasium.make("cc_rl/TendonArmAvoid-v1", render_mode=None, config=None, **kwargs)``. The
configuration starts from :func:`default_config`; ``config`` (nested by section, or flat field names)
overrides it, then ``kwargs`` (same rules) override that. Any field of a section may be given flat,
e.g. ``tip_noise_std_m=0.002``, ``max_episode_steps=200``, ``reward_mode="constrained"``,
``repulsion_gain=2e-6``. Unknown keys raise ``ValueError`` naming them; invalid values raise the config
dataclass's ``ValueError`` naming the field. Sensor precedence: ``SensorConfig`` defaults < the
scenario's ``sensor:`` block < explicit values here. Planner precedence (residual variant): the
``base_planner`` preset < explicit ``planner`` fields.

``reset(seed=None, options=None)``; ``options={"episode": EpisodeSpec}`` replays a given episode.

## Version History

* v1: reward under which colliding never pays (``reward_mode``), residual with full authority on a
  selectable base (``base_planner``, default ``tuned``; ``residual_scale = 2``), observations scaled to
  order 1 with estimated clearance features and the base action, episodes certified avoidable under
  the motor limit.
* v0: initial release (removed: its reward made colliding cheaper than surviving).
"""  # noqa: E501 (the observation table's rows are longer)

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Mapping, Optional, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cc_rl import scenarios as _scenarios
from cc_rl.config import (
    BASE_PLANNERS,
    ArmConfig,
    EKFConfig,
    PlannerConfig,
    SensorConfig,
    TaskConfig,
    base_planner_config,
    from_dict,
    policy_kind,
)
from cc_rl.envs.batch_sim import BatchSim
from cc_rl.envs.layout import as_real_array, obs_bounds
from cc_rl.envs.policy_base import check_policy_base, compose, is_policy_base, with_base

__all__ = ["TendonArmAvoidEnv", "TendonArmAvoidResidualEnv", "default_config", "resolve_config", "build_sim", "SimSetup"]

_SECTIONS = {"arm": ArmConfig, "sensor": SensorConfig, "ekf": EKFConfig, "planner": PlannerConfig, "task": TaskConfig}
_TOP = ("scenario", "max_obstacles", "n_body_points", "residual_scale", "base_planner", "shield")
# flat field name -> section (field names are unique across the sections)
_FLAT: Dict[str, str] = {}
for _sec, _cls in _SECTIONS.items():
    for _f in dataclasses.fields(_cls):
        assert _f.name not in _FLAT and _f.name not in _TOP, f"ambiguous config field {_f.name}"
        _FLAT[_f.name] = _sec


def default_config() -> Dict[str, Any]:
    """Every knob of the env, once, nested by concern (units in the names; see cc_rl.config).

    * ``scenario`` (str): bundled scenario name (:data:`cc_rl.scenarios.SCENARIOS`) or YAML path.
    * ``max_obstacles`` (int): obstacle slots K in the observation (scenarios use up to 3).
    * ``n_body_points`` (int): backbone points of the true-body polyline for collision checks.
    * ``residual_scale`` (float or None): None = the action is the command; a number = residual
      variant, ``a = clip(base + residual_scale * r, -1, 1)`` (default 2: full authority).
    * ``base_planner`` (str or mapping): the residual variant's base, ``"tuned"`` (default),
      ``"paper"`` (Table I), ``"tip-only"``, or a mapping of PlannerConfig fields over Table I
      (:func:`cc_rl.config.base_planner_config`); or a policy run beside the step
      (:mod:`cc_rl.envs.policy_base`): ``"mpc"``, an ``"mpc:KEY=VALUE..."`` variant, the safety filter
      ``"tuned+cbf"`` (or ``"paper+cbf"``, ``"tuned+cbf:KEY=VALUE..."``), or the path of a
      direct model ``.zip`` (e.g. a DAgger student). Privileged bases are refused. The direct variant
      has no base: a name is only checked (its ``planner`` is Table I with the explicit ``planner``
      fields, unused by the step).
    * ``shield`` (bool): residual variant on a safety-filter base only: the filter also projects the
      applied action ``base + residual_scale * r``, so that the agent cannot leave its safe set
      (:mod:`cc_rl.envs.policy_base`); default False (the residual is added after the filter).
    * ``arm`` (ArmConfig): segment, tendon limits, motor limit, body radius, dt.
    * ``sensor`` (SensorConfig): tip noise, missing readings, obstacle tracker noise. ``None`` values
      are inherited from the scenario's ``sensor:`` block, else from SensorConfig's defaults.
    * ``ekf`` (EKFConfig): P0, Q, R of eq. 13 (Table I).
    * ``planner`` (PlannerConfig): fields overriding the base planner's (``None`` = the preset's).
    * ``task`` (TaskConfig): episode length, goal tolerance, reward mode and weights.
    """
    cfg: Dict[str, Any] = {
        "scenario": "random",
        "max_obstacles": 3,
        "n_body_points": 33,
        "residual_scale": None,
        "base_planner": "tuned",
        "shield": False,
    }
    for sec, cls in _SECTIONS.items():
        cfg[sec] = dataclasses.asdict(cls())
    cfg["sensor"] = {k: None for k in cfg["sensor"]}
    cfg["planner"] = {k: None for k in cfg["planner"]}
    return cfg


class UnknownConfigKeyError(TypeError, ValueError):
    """An unknown config key. A ValueError, as every bad config is here, and, for keyword arguments, a
    TypeError that begins with Python's own message (``... got an unexpected keyword argument 'x'``), so
    that libraries that pass optional keywords and drop them when the env refuses them in Python's usual
    way (TorchRL's ``GymEnv`` passes ``frameskip``) work unchanged."""


def merge_config(
    cfg: Dict[str, Any],
    over: Optional[Mapping[str, Any]],
    where: str,
    top: Tuple[str, ...],
    sections: Mapping[str, type],
    flat: Mapping[str, str],
) -> None:
    """Update ``cfg`` (a ``default_config()``) in place with ``over``: a ``top`` key, a section (a
    mapping of that section's fields), or a flat field name (``flat``: field -> its section).
    :class:`UnknownConfigKeyError` naming every unknown key; ``where`` names the source in messages."""
    if over is None:
        return
    if not isinstance(over, Mapping):
        raise ValueError(f"{where} must be a mapping, got {type(over).__name__}")
    unknown = []
    for k, v in over.items():
        if k in top:
            cfg[k] = v
        elif k in sections:
            if not isinstance(v, Mapping):
                raise ValueError(f"{where}[{k!r}] must be a mapping of {sections[k].__name__} fields, got {type(v).__name__}")
            bad = sorted(set(v) - set(cfg[k]))
            if bad:
                unknown += [f"{k}.{b}" for b in bad]
            cfg[k].update({kk: vv for kk, vv in v.items() if kk in cfg[k]})
        elif k in flat:
            cfg[flat[k]][k] = v
        else:
            unknown.append(k)
    if unknown:
        first_top = [k for k in unknown if "." not in k]
        python_says = (
            f" (__init__() got an unexpected keyword argument {first_top[0]!r})" if first_top and where == "keyword arguments" else ""
        )
        raise UnknownConfigKeyError(
            f"unknown config key(s) {sorted(unknown)} in {where}; valid keys: {list(top) + list(sections)} "
            f"or any field name of those sections (e.g. tip_noise_std_m, max_episode_steps){python_says}"
        )


def _merge(cfg: Dict[str, Any], over: Optional[Mapping[str, Any]], where: str) -> None:
    merge_config(cfg, over, where, _TOP, _SECTIONS, _FLAT)


def resolve_config(config: Optional[Mapping[str, Any]] = None, **kwargs: Any) -> Dict[str, Any]:
    """``default_config()`` updated by ``config`` then by ``kwargs`` (nested or flat keys)."""
    cfg = default_config()
    _merge(cfg, config, "config")
    _merge(cfg, kwargs, "keyword arguments")
    return cfg


class SimSetup:
    """A resolved configuration and the :class:`~cc_rl.envs.batch_sim.BatchSim` built from it.

    The ONE config -> BatchSim builder shared by the single env and the batched VectorEnv
    (:func:`build_sim`). Attributes: ``config`` (resolved dict), ``scenario``, ``arm``, ``sensor``,
    ``ekf``, ``planner``, ``task``, ``sim``.
    """

    __slots__ = ("config", "scenario", "arm", "sensor", "ekf", "planner", "task", "sim", "sampler", "policy_base")

    def __init__(self, config, scenario, arm, sensor, ekf, planner, task, sim, policy_base=None) -> None:
        #: the residual variant's base when it is a policy (an MPC name or a model zip, see
        #: cc_rl.envs.policy_base): then ``sim`` is a direct sim and the env composes the action
        self.policy_base: Optional[str] = policy_base
        self.config, self.scenario, self.arm, self.sensor = config, scenario, arm, sensor
        self.ekf, self.planner, self.task, self.sim = ekf, planner, task, sim
        self.sampler = _scenarios.EpisodeSampler(scenario, arm, sensor, task.max_episode_steps, sim.max_obstacles)

    def sample_episode(self, rng: np.random.Generator) -> Any:
        """Draw one episode from ``rng`` exactly as the single env's ``reset`` does
        (= ``scenarios.sample_episode(rng, scenario, arm, sensor, max_steps=T, max_obstacles=K)``)."""
        return self.sampler.sample(rng)

    def draw_into_sim(self, i: int, rng: np.random.Generator, rngs: Any = None) -> Any:
        """Draw arm ``i``'s next episode from ``rng`` straight into the sim (the compiled path; the
        same episode as :meth:`sample_episode`). ``rngs``: optionally a numba typed List holding
        ``rng`` at index ``i`` (cheaper to hand to the kernel). Returns the episode's source for
        :meth:`episode_spec`: the generator state it was drawn from (or the spec itself after the
        exact fallback)."""
        bitgen = rng.bit_generator
        src = (type(bitgen), bitgen.state)
        if self.sampler.draw_into(self.sim, i, rng if rngs is None else rngs) == 0:
            return src
        bitgen.state = src[1]  # the kernel could not decide alone: the sampler's exact fallback
        spec = self.sample_episode(rng)
        self.sim.load_episode(i, spec)
        return spec

    def episode_spec(self, src: Any) -> Any:
        """The EpisodeSpec of a :meth:`draw_into_sim` source (redrawn from its generator state)."""
        if isinstance(src, tuple):
            bitgen_type, state = src
            g = np.random.Generator(bitgen_type())
            g.bit_generator.state = state
            return self.sample_episode(g)
        return src

    def __getstate__(self) -> Dict[str, Any]:
        return {k: getattr(self, k) for k in self.__slots__}

    def __setstate__(self, state: Dict[str, Any]) -> None:
        for k, v in state.items():
            setattr(self, k, v)


def build_sim(
    num_envs: int,
    config: Optional[Mapping[str, Any]] = None,
    kwargs: Optional[Mapping[str, Any]] = None,
    *,
    variant: Optional[type[TendonArmAvoidEnv]] = None,
    **sim_kwargs: Any,
) -> SimSetup:
    """Resolve ``config`` then ``kwargs`` over :func:`default_config` (with the variant's default
    ``residual_scale``; ``variant`` = :class:`TendonArmAvoidEnv` (default) or
    :class:`TendonArmAvoidResidualEnv`), validate, and build a ``BatchSim(num_envs)``.
    ``sim_kwargs`` go to :class:`~cc_rl.envs.batch_sim.BatchSim` (e.g. ``parallel``)."""
    variant = TendonArmAvoidEnv if variant is None else variant
    cfg = default_config()
    cfg["residual_scale"] = variant._default_residual_scale
    _merge(cfg, config, "config")
    _merge(cfg, kwargs, "keyword arguments")
    variant._check_variant(cfg)
    sc = cfg["scenario"]
    scenario = sc if isinstance(sc, _scenarios.Scenario) else _scenarios.load_scenario(sc)
    arm = from_dict(ArmConfig, cfg["arm"])
    explicit_sensor = {k: v for k, v in cfg["sensor"].items() if v is not None}
    sensor = _scenarios.resolve_sensor(scenario, explicit_sensor)
    ekf = from_dict(EKFConfig, cfg["ekf"])
    explicit_planner = {k: v for k, v in cfg["planner"].items() if v is not None}
    base = cfg["base_planner"]
    policy_base = None
    if not isinstance(cfg["shield"], bool):
        raise ValueError(f"shield must be True or False, got {cfg['shield']!r}")
    if cfg["shield"] and (cfg["residual_scale"] is None or not isinstance(base, str) or policy_kind(base) != "filter"):
        raise ValueError(f"shield=True needs the residual variant on a safety-filter base (e.g. base_planner='tuned+cbf'), got {base!r}")
    if is_policy_base(base):
        # an MPC or a model zip: it runs outside the compiled step (cc_rl.envs.policy_base), on a direct sim
        check_policy_base(base)
        policy_base = None if cfg["residual_scale"] is None else str(base)
        base = PlannerConfig()
    elif cfg["residual_scale"] is None and isinstance(base, str):
        # the direct variant has no base: the name is checked, its file (tuned) not needed
        if base not in BASE_PLANNERS:
            base_planner_config(base)  # the error naming the value and the choices
        base = PlannerConfig()
    planner = dataclasses.replace(base_planner_config(base), **explicit_planner)
    task = from_dict(TaskConfig, cfg["task"])
    sim = BatchSim(
        num_envs,
        arm,
        ekf,
        planner,
        task,
        max_obstacles=cfg["max_obstacles"],
        n_body_points=cfg["n_body_points"],
        residual_scale=None if policy_base is not None else cfg["residual_scale"],
        **sim_kwargs,
    )
    return SimSetup(cfg, scenario, arm, sensor, ekf, planner, task, sim, policy_base)


class TendonArmAvoidEnv(gym.Env):
    """Tendon-driven continuum arm reaching a goal among moving spheres, from EKF estimates only.

    See the module docstring for the observation, action, reward, termination, info and scenarios.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 40}
    _default_residual_scale: Optional[float] = None
    #: the observation has the residual layout (the base action last)
    residual = False

    def __init__(self, render_mode: Optional[str] = None, config: Optional[Mapping[str, Any]] = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        setup = build_sim(1, config, kwargs, variant=type(self))
        self.config = setup.config
        self.scenario, self.arm, self.sensor, self.ekf = setup.scenario, setup.arm, setup.sensor, setup.ekf
        self.planner, self.task, self.sim = setup.planner, setup.task, setup.sim
        self._setup = setup
        self.observation_space = spaces.Box(self.sim.obs_low, self.sim.obs_high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self._episode_src: Any = None  # see the `episode` property
        self._abuf = np.zeros((1, 3))
        self._renderer: Any = None
        self._viewer: Any = None

    @property
    def episode(self) -> Optional[Any]:
        """The current episode's ``EpisodeSpec`` (hidden truth: for oracles and analysis only; None
        before the first reset). Sampled episodes go straight into the simulator; the spec is redrawn
        on first access from the generator state the episode was drawn from (the same spec)."""
        if isinstance(self._episode_src, tuple):
            self._episode_src = self._setup.episode_spec(self._episode_src)
        return self._episode_src

    @staticmethod
    def _check_variant(cfg: Dict[str, Any]) -> None:
        rs = cfg["residual_scale"]
        if rs is not None and (isinstance(rs, bool) or not isinstance(rs, (int, float)) or not np.isfinite(rs) or rs <= 0):
            raise ValueError(f"residual_scale must be None or a finite number > 0, got {rs!r}")

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        spec = _episode_option(options)
        super().reset(seed=seed)
        if spec is None:
            self._episode_src = self._setup.draw_into_sim(0, self.np_random)
        else:
            self.sim.load_episode(0, spec)
            self._episode_src = spec
        if self.render_mode == "human":
            self.render()
        return self.sim.obs[0].copy(), self.sim.info_dict(0)

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        if self._episode_src is None:  # as gymnasium.make's envs (its order checker): no phantom arm before reset
            raise gym.error.ResetNeeded("call reset() before step()")
        a = as_real_array(action)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,), got shape {a.shape}")
        buf = self._abuf
        try:
            buf[0] = a
        except (TypeError, ValueError):
            raise ValueError(f"action must be 3 real numbers, got {action!r}") from None
        sim = self.sim
        try:
            sim.advance(buf)  # buf: this env's own float64 (1, 3) buffer, what BatchSim.step would convert to
        except ValueError:
            raise ValueError(f"action must be finite, got {np.asarray(action).tolist()}; the state is unchanged") from None
        if self.render_mode == "human":
            self.render()
        flags = sim.flags[0]
        return sim.obs[0].copy(), float(sim.reward[0]), bool(flags[0]), bool(flags[1]), sim.info_dict(0)

    # ------------------------------------------------------------------ rendering
    def _frame(self) -> np.ndarray:
        if self._renderer is None:
            from cc_rl.envs.render import Renderer  # lazy: matplotlib only when rendering

            self._renderer = Renderer(self.arm)
        return self._renderer.render(**self.sim.render_state(0), readout=self._readout())

    def _readout(self) -> str:
        """The frame's text: time, the true body's clearance (mm) and tip error (mm), collision so far."""
        sim = self.sim
        clear = float(sim.clearance_m[0])
        clear_s = "   none" if clear >= 1.0 else f"{1000 * clear:5.1f} mm"
        return (
            f"t = {int(sim.step_count[0]) * self.arm.dt_s:5.2f} s   clearance {clear_s}   tip error "
            f"{1000 * float(sim.tip_error_m[0]):5.1f} mm" + ("   COLLIDED" if bool(sim.ever_collided[0] > 0.5) else "")
        )

    def render(self) -> Optional[np.ndarray]:
        """``rgb_array``: the frame (H, W, 3) uint8 (true body, estimate, PSPs, true obstacles, goal);
        ``human``: show it in a matplotlib window (a warning, no failure, when headless)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array' or 'human' to make()")
            return None
        frame = self._frame()
        if self.render_mode == "rgb_array":
            return frame
        if self._viewer is None:
            from cc_rl.envs.render import HumanViewer

            self._viewer = HumanViewer(pause_s=1.0 / self.metadata["render_fps"])
        self._viewer.show(frame)
        return None

    def close(self) -> None:
        for name in ("_renderer", "_viewer"):
            obj = getattr(self, name, None)
            if obj is not None and hasattr(obj, "close"):
                obj.close()
            setattr(self, name, None)

    # ------------------------------------------------------------------ pickling (SubprocVecEnv)
    def __getstate__(self) -> Dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None
        state["_viewer"] = None
        return state

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__dict__.update(state)


class TendonArmAvoidResidualEnv(TendonArmAvoidEnv):
    """Residual variant: the action is a residual ``r`` on the base potential-field planner
    (``base_planner``), applied ``a = clip(base + residual_scale * r, -1, 1)`` (default
    ``residual_scale = 2``: any action in [-1, 1]^3 is reachable from any base)."""

    _default_residual_scale = 2.0

    def __init__(self, render_mode: Optional[str] = None, config: Optional[Mapping[str, Any]] = None, **kwargs: Any) -> None:
        super().__init__(render_mode, config, **kwargs)
        #: the base when it is a policy (an MPC by name or a model zip, cc_rl.envs.policy_base), else None
        self.policy_base: Optional[Any] = None
        if self._setup.policy_base is not None:
            from cc_rl.envs.policy_base import PolicyBase

            self.policy_base = PolicyBase(self._setup.policy_base, self.arm, self.sim.max_obstacles, 1, shield=self.config["shield"])
            low, high = obs_bounds(self.sim.max_obstacles, True)
            self.observation_space = spaces.Box(low, high, dtype=np.float32)

    residual = True

    @staticmethod
    def _check_variant(cfg: Dict[str, Any]) -> None:
        if cfg["residual_scale"] is None:
            raise ValueError("residual_scale must be a finite number > 0 for the residual variant, got None")
        TendonArmAvoidEnv._check_variant(cfg)

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        pb = self.policy_base
        if pb is None:
            return obs, info
        base = pb.update(obs[None], np.ones(1, dtype=bool))[0]
        info["base_action"], info["residual_action"] = base.copy(), np.zeros(3)
        return with_base(obs, base), info

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        pb = self.policy_base
        if pb is None or self._episode_src is None:
            return super().step(action)
        r = as_real_array(action).astype(np.float64)
        if r.shape != (3,):
            raise ValueError(f"action must have shape (3,), got shape {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError(f"action must be finite, got {r.tolist()}; the state is unchanged")
        base = pb.action[0]
        applied, clipped = compose(base, r, float(self.config["residual_scale"]))
        if pb.shielded:
            applied = pb.shield(applied[None])[0]
        obs, reward, terminated, truncated, info = super().step(applied)
        info["base_action"], info["residual_action"] = base.copy(), clipped
        # the base of the next step; on the episode's final observation a fresh instance's (module doc)
        nxt = pb.final(obs)[0] if (terminated or truncated) else pb.update(obs[None], np.zeros(1, dtype=bool))[0]
        return with_base(obs, nxt), reward, terminated, truncated, info


def _episode_option(options: Optional[Dict[str, Any]]) -> Optional[_scenarios.EpisodeSpec]:
    """The ``EpisodeSpec`` of ``reset(options={"episode": spec})``, or None; ValueError for anything else."""
    return episode_option(options, _scenarios.EpisodeSpec, "an EpisodeSpec (e.g. from cc_rl.scenarios.EpisodeSampler)")


def episode_option(options: Optional[Dict[str, Any]], episode_type: type, what: str) -> Any:
    """The episode of ``reset(options={"episode": ep})`` (an instance of ``episode_type``, described as
    ``what`` in the error), or None; ValueError naming the problem for any other option or value."""
    if options is None:
        return None
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
    unknown = sorted(set(options) - {"episode"})
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; valid: ['episode']")
    ep = options.get("episode")
    if ep is not None and not isinstance(ep, episode_type):
        raise ValueError(f"options['episode'] must be {what}, got {type(ep).__name__} {ep!r:.200}")
    return ep
