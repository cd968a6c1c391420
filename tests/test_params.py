"""Parameters: defaults, TOML loading, and refusals that name the field."""

from __future__ import annotations

import pytest

from mission.params import MissionParams, ParamError, from_dict, load_params


def test_defaults_are_valid_and_match_spec():
    p = MissionParams()
    assert (p.pipeline.r_s, p.pipeline.r_a, p.pipeline.r_l, p.pipeline.r_x) == (
        0.15, 0.6, 2.0, 0.5)  # swarmcap's ring; the paper's is 1.5 m (below)
    assert p.pipeline.v_max == 5.0 and p.pipeline.v_e == 0.5
    paper = MissionParams.for_method("paper").pipeline
    assert (paper.r_l, paper.r_c) == (1.5, 4.5)
    assert (paper.k1, paper.k2, paper.k3, paper.k4) == (1, 3, 2, 1)
    # swarmcap's tube term is linear, 0.5 at r_x - r_s (1.4 / s): see test_pipeline
    assert (p.pipeline.k1, p.pipeline.k2, p.pipeline.k3, p.pipeline.k4) == (1, 3, 0.5, 1)
    g = p.game
    assert (g.s1, g.s2, g.s3, g.rp, g.re, g.horizon) == (10, 0, 0, 1, 4, 2)
    assert p.dt == 0.03 and g.steps == 67


def test_method_presets_differ_where_spec_says():
    paper = MissionParams.for_method("paper")
    ours = MissionParams.for_method("swarmcap")
    assert paper.assignment == "greedy" and ours.assignment == "cyclic"
    assert paper.pipeline.spacing == "paper" and ours.pipeline.spacing == "slots"
    assert paper.pipeline.ring_spacing == 0 and ours.pipeline.ring_spacing > 0
    assert paper.game.solver == "iterative" and ours.game.solver == "riccati"
    # The delay compensation is swarmcap's; the paper's method stays as printed.
    assert ours.predict and ours.bias_tau > 0 and ours.pipeline.deficit_ff
    assert ours.pipeline.tube == "linear" and ours.pipeline.k_vel == 0.0
    assert not paper.predict and paper.bias_tau == 0 and not paper.pipeline.deficit_ff
    assert paper.pipeline.tube == "paper" and paper.pipeline.accel_ff == 0.0
    assert paper.pipeline.spacing_arc == 0.0 and paper.game.lead == 0.1
    # Overrides apply on top of the preset.
    assert MissionParams.for_method("paper", pipeline={"v_e": 0.7}).pipeline.v_e == 0.7


def test_load_toml(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text('method = "paper"\n[pipeline]\nr_l = 2.0\nr_c = 6\n[game]\nhorizon = 1.5\n')
    p = load_params(f)
    assert p.method == "paper" and p.pipeline.r_l == 2.0 and p.pipeline.r_c == 6.0
    assert p.game.horizon == 1.5 and p.assignment == "greedy"


@pytest.mark.parametrize(
    "data, words",
    [
        ({"pipeline": {"r_x": 2.5}}, ["pipeline.r_x", "2.5", "< r_l"]),
        ({"pipeline": {"r_x": 2.0, "r_l": 1.5}}, ["pipeline.r_x", "2.0", "< r_l"]),
        ({"pipeline": {"r_a": 0.1}}, ["pipeline.r_a", "0.1", "> r_s"]),
        ({"pipeline": {"r_a": 0.15}}, ["pipeline.r_a", "0.15", "> r_s"]),
        ({"pipeline": {"v_max": 0}}, ["pipeline.v_max", "0", "> 0"]),
        ({"pipeline": {"v_max": -1.0}}, ["pipeline.v_max", "-1.0", "> 0"]),
        ({"game": {"rp": 4.0, "re": 1.0}}, ["game.horizon", "conjugate time"]),
        ({"pipeline": {"wheelbase": 1}}, ["pipeline.wheelbase", "unknown key"]),
        ({"colour": "red"}, ["colour", "unknown key"]),
        ({"method": "magic"}, ["method", "magic", "paper, swarmcap"]),
        ({"pipeline": {"r_l": "wide"}}, ["pipeline.r_l", "number"]),
        ({"pipeline": 3}, ["pipeline", "table"]),
        ({"capture": {"gap_tolerance": 1.5}}, ["capture.gap_tolerance", "(0, 1)"]),
        ({"game": {"max_iter": 0}}, ["game.max_iter", ">= 1"]),
    ],
)
def test_invalid_values_are_refused_with_the_field_named(data, words):
    with pytest.raises(ParamError) as e:
        from_dict(data)
    for w in words:
        assert w in str(e.value)


def test_conjugate_point_inside_horizon_refused_but_short_horizon_accepted():
    # rp > re: conjugate time (3 / (s1 |g|))^(1/3) with g = 1/rp - 1/re.
    g = abs(1 / 2.0 - 1 / 1.0)
    t_star = (3 / (10 * g)) ** (1 / 3)
    with pytest.raises(ParamError, match="conjugate"):
        from_dict({"game": {"rp": 2.0, "re": 1.0, "horizon": t_star * 1.1}})
    p = from_dict({"game": {"rp": 2.0, "re": 1.0, "horizon": t_star * 0.9, "lead": 0.05}})
    assert p.game.horizon < t_star


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ParamError, match="no such file"):
        load_params(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("pipeline = [")
    with pytest.raises(ParamError, match="bad.toml: not valid TOML"):
        load_params(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("[pipeline]\nr_x = 9\n")
    with pytest.raises(ParamError, match="wrong.toml: pipeline.r_x"):
        load_params(wrong)


def test_replace_validates():
    p = MissionParams()
    assert p.replace(pipeline={"v_e": 0.8}).pipeline.v_e == 0.8
    with pytest.raises(ParamError, match="pipeline.v_e"):
        p.replace(pipeline={"v_e": 6.0})


def test_kernel_tuple_carries_every_value():
    kp = MissionParams.for_method("paper").kernel()
    assert kp.spacing == 0 and kp.assignment == 0 and kp.solver == 1
    assert kp.r_l == 1.5 and kp.steps == 67 and kp.hi_z == 5.5


def test_ring_grows_with_the_swarm_only_when_asked():
    ours = MissionParams()
    assert ours.sized_for(4) == ours  # 4 x 1.2 m fits on the 2 m ring
    big = ours.sized_for(32)
    assert big.pipeline.r_l == pytest.approx(32 * 1.2 / (2 * 3.141592653589793))
    grown = big.pipeline.r_c - big.pipeline.r_l
    assert grown == pytest.approx(ours.pipeline.r_c - ours.pipeline.r_l)
    boosted = ours.replace(pipeline={"k_vel": 1.5})
    assert boosted.sized_for(32).pipeline.k_vel == pytest.approx(
        1.5 * ours.pipeline.r_l / big.pipeline.r_l)
    paper = MissionParams.for_method("paper")
    assert paper.sized_for(32) == paper


def test_the_predictors_vehicle_model_is_a_mission_table(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text("[vehicle]\ndelay_h = 0.1\natt_p = 3.0\n")
    p = load_params(f)
    assert p.vehicle.delay_h == 0.1 and p.vehicle.att_p == 3.0
    assert "delay_h" not in p.kernel()._fields  # passed to the step as an array
    with pytest.raises(ParamError, match=r"vehicle\.delay_h = -1"):
        from_dict({"vehicle": {"delay_h": -1}})


def test_the_method_as_recorded_on_px4_is_a_variant():
    from mission.methods import RECORDED, variant_params

    rec = variant_params("swarmcap-recorded")
    assert not rec.predict and rec.pipeline.k_vel == 1.5 and rec.pipeline.tube == "paper"
    assert rec.pipeline.ring_spacing == 0.9 and rec.game.lead == 0.1
    assert rec.pipeline.k3 == 2.0 and not rec.safety.predicted
    assert set(RECORDED) <= {"predict", "bias_tau", "pipeline", "game", "safety"}
