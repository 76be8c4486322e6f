"""The packed layouts of the compiled code (cc_rl/_nb/layouts.py): offsets generated from one field list
per buffer, and the parameter vectors packed from their declared sources."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cc_rl._nb import layouts as L
from cc_rl.config import ArmConfig, EKFConfig, PlannerConfig, TaskConfig
from cc_rl.envs.batch_sim import BatchSim
from cc_rl.scenarios import SCENARIOS, EpisodeSampler, load_scenario, resolve_sensor


def test_offsets_follow_the_widths_in_order():
    assert L.offsets("X_", (("A", 3), ("B", 0), ("C", 2)), "N_X") == {"X_A": 0, "X_B": 3, "X_C": 3, "N_X": 5}
    assert (L.R_CENTRE, L.R_TRACKED, L.R_TRACKED_VEL, L.R_TAIL) == (0, 3, 6, 9)  # blocks of K slots, 3 per slot
    assert (L.RT_TIP_NOISE, L.RT_MISSING, L.N_ROW_TAIL) == (0, 3, 4)
    assert (L.WS_CENTRES, L.WS_PRESENT, L.N_SCRATCH_SLOT) == (0, 3, 4)


def test_every_packed_slot_declares_its_source():
    for fields in (L.PARAMS, L.SCENARIO):
        assert all(len(f) == 3 and (callable(f[2]) or isinstance(f[2], str)) for f in fields)


def test_the_sims_parameters_are_the_configs_values_in_their_slots():
    arm = ArmConfig(tendon_distance_m=0.0123, max_tendon_speed_m_s=0.017, body_radius_m=0.011)
    planner = PlannerConfig(attraction_gain_1_s=2.5, n_psp=4, whole_body=False)
    task = TaskConfig(max_episode_steps=321, reward_mode="constrained", effort_weight=0.07)
    for residual_scale in (None, 0.4):
        sim = BatchSim(2, arm, EKFConfig(), planner, task, max_obstacles=2, n_body_points=17, residual_scale=residual_scale)
        prm = sim.planner_params[0]  # the packed parameters (all slots)
        expected = {
            L.P_D: 0.0123,
            L.P_VMAX: 0.017,
            L.P_BODY_R: 0.011,
            L.P_DT: arm.dt_s,
            L.P_C: 2.5,
            L.P_NPSP: 4,
            L.P_WHOLE: 0.0,
            L.P_T: 321,
            L.P_K: 2,
            L.P_NBODY: 17,
            L.P_TERM: 0.0,  # constrained: no termination on collision
            L.P_PEN: 0.0,
            L.P_WE: 0.07,
            L.P_RES: float(residual_scale is not None),
            L.P_RESSCALE: residual_scale or 0.0,
            L.P_QC: 0.5 * (arm.tendon_min_m + arm.tendon_max_m),
            L.P_QH: 0.5 * (arm.tendon_max_m - arm.tendon_min_m),
        }
        assert {k: prm[k] for k in expected} == expected


def test_the_samplers_parameters_are_the_scenarios_values_in_their_slots():
    arm = ArmConfig()
    for name in SCENARIOS:
        sc = load_scenario(name)
        sensor = resolve_sensor(sc, {"missing_reading_prob": 0.15})
        sp = EpisodeSampler(sc, arm, sensor, 400, 5).params
        lo, hi = sc.obstacles.initial_clearance_m
        assert sp[L.SP_IC_LO] == lo and sp[L.SP_IC_HI] == (math.inf if hi is None else hi)
        assert sp[L.SP_ES_MODE] == L.ESTIMATE_MODES.index(sc.estimate.mode)
        assert sp[L.SP_ST_FIXED] == (sc.start.mode == "fixed")
        if sc.start.mode == "fixed":
            assert list(sp[L.SP_ST_Q : L.SP_ST_Q + 3]) == list(sc.start.q_m)
        else:
            assert not sp[L.SP_ST_Q : L.SP_ST_Q + 3].any()
        assert (sp[L.SP_N0], sp[L.SP_N1]) == tuple(sc.obstacles.count) and sp[L.SP_MISS_P] == 0.15
        assert list(sp[L.SP_BOX_LO : L.SP_BOX_LO + 3]) == list(sc.obstacles.box_min_m)
        assert sp[L.SP_VSTEP] == arm.max_tendon_speed_m_s * arm.dt_s
        assert np.isfinite(np.delete(sp, L.SP_IC_HI)).all()


def test_a_source_that_names_nothing_is_an_error_naming_the_slot():
    fields = (("A", 1, "arm.dt_s"), ("B", 1, "arm.no_such_field"))
    with pytest.raises(ValueError, match=r"packing field 'B' from 'arm.no_such_field': AttributeError"):
        L.pack_into(np.zeros(2), fields, {"arm": ArmConfig()})
    with pytest.raises(ValueError, match=r"packing field 'A' from 'arm.dt_s': KeyError"):
        L.pack_into(np.zeros(2), fields, {"ekf": EKFConfig()})
    out = L.pack_into(np.zeros(2), fields, {"arm": dataclasses.replace(ArmConfig())}, names=["A"])
    assert out.tolist() == [ArmConfig().dt_s, 0.0]  # only the named slots


def test_packing_refuses_an_array_of_another_width_and_a_name_the_layout_lacks():
    fields = (("A", 1, "arm.dt_s"), ("B", 3, lambda s: (1.0, 2.0, 3.0)))
    with pytest.raises(ValueError, match=r"shape \(3,\); the layout is \(4,\)"):
        L.pack_into(np.zeros(3), fields, {"arm": ArmConfig()})
    with pytest.raises(ValueError, match=r"no such fields to pack: \['AA'\]"):
        L.pack_into(np.zeros(4), fields, {"arm": ArmConfig()}, names=["AA"])
    assert L.pack_into(np.zeros(4), fields, {"arm": ArmConfig()}).tolist() == [ArmConfig().dt_s, 1.0, 2.0, 3.0]
