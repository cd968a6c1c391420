"""`swarmcap eval`: the table, the JSON, the plots, the errors, and a Dask cluster."""

from __future__ import annotations

import json

import pytest

from gcs.cli import main


def _json(capsys, *argv):
    assert main(["eval", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_has_every_figure(capsys):
    out = _json(capsys, "--episodes", "6", "--pursuers", "4", "--method", "swarmcap", "paper",
                "--workers", "1", "--seed", "3")
    for m in ("swarmcap", "paper"):
        s = out["methods"][m]
        for key in ("success_rate", "capture_time_mean_s", "path_length_mean_m", "collisions",
                    "min_separation_m", "episodes", "success_rate_ci95"):
            assert key in s
        assert s["episodes"] == 6 and s["success_rate"] == 1.0 and s["collisions"] == 0
        assert s["success_rate_ci95"][0] < 1.0  # 6 episodes leave room for doubt


def test_table_is_printed_with_a_progress_bar(capsys):
    assert main(["eval", "--episodes", "3", "--method", "swarmcap", "--workers", "1"]) == 0
    out, err = capsys.readouterr()
    assert "capture success rate" in out and "capture time (s)" in out
    assert "+-20%" in out and "episodes" in err


@pytest.mark.parametrize("argv, words", [
    (["--method", "magic"], "unknown method 'magic'"),
    (["--episodes", "0"], "--episodes 0: must be > 0"),
    (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach scheduler"),
    (["--gap-tolerance", "2"], "capture.gap_tolerance"),
])
def test_bad_arguments_are_one_line_errors(capsys, argv, words):
    assert main(["eval", "--episodes", "2", "--workers", "1", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_same_seed_same_results_on_a_dask_cluster(capsys):
    from dask.distributed import LocalCluster

    args = ["--episodes", "30", "--method", "swarmcap", "--seed", "5",
            "--target", "random"]
    alone = _json(capsys, *args, "--workers", "1")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        spread = _json(capsys, *args, "--scheduler", cluster.scheduler_address)
    assert alone["methods"] == spread["methods"]


def test_plots_are_written(tmp_path, capsys):
    assert main(["eval", "--episodes", "3", "--method", "swarmcap", "--workers", "1",
                 "--plots", str(tmp_path), "--sweep-episodes", "2"]) == 0
    for name in ("capture_time", "success_vs_n", "trajectories_3d", "distance_to_target"):
        f = tmp_path / f"{name}.png"
        assert f.exists() and f.stat().st_size > 10_000


def test_config_overrides_only_what_it_sets(tmp_path):
    from gcs.cli import build_parser
    from gcs.cli.analysis import _plan
    from mission.methods import variant_params

    f = tmp_path / "m.toml"
    f.write_text("[game]\nsolver = 'riccati'\n[pipeline]\nv_e = 0.6\n")
    args = build_parser().parse_args(["eval", "--method", "paper", "--config", str(f)])
    p = variant_params("paper", _plan(args).overrides)
    assert p.game.solver == "riccati" and p.pipeline.v_e == 0.6
    assert p.pipeline.spacing == "paper" and p.assignment == "greedy"  # the variant's own
    f.write_text("[pipeline]\nr_x = 5.0\n")
    assert main(["eval", "--config", str(f), "--episodes", "1"]) == 2


def test_robustness_table_has_a_row_for_every_target_vehicle_and_size(capsys):
    from gcs.analysis.robustness import KEYS, TARGETS, VEHICLES

    rows = json.loads(_robust(capsys, "--json"))
    assert len(rows) == len(TARGETS) * len(VEHICLES)
    assert {(r["target"], r["vehicle"]) for r in rows} == {
        (t, v) for t in TARGETS for v, _ in VEHICLES}
    for r in rows:
        assert set(KEYS) <= set(r) and r["n"] == 4
        assert r["target_speed_mean_mps"] > 0.3  # every target really runs
    held = [r for r in rows if r["success_rate"] == 1.0]
    assert held and all(0 <= r["ring_wobble_rms_m"] < 0.5 for r in held)
    text = _robust(capsys)
    assert "wobble (m)" in text and "delay +60 ms" in text and "target v (m/s)" in text


def _robust(capsys, *extra):
    assert main(["eval", "--robustness", "--episodes", "1", "--pursuers", "4", "--hold", "4",
                 "--workers", "1", "--seed", "2", *extra]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("argv, words", [
    (["--robustness", "--method", "swarmcap", "paper"], "--robustness: one method at a time"),
    (["--vehicle", "/nonexistent/vehicle.toml"], "--vehicle:"),
    (["--hold", "-1"], "--hold -1.0: must be"),
])
def test_robustness_arguments_are_checked(capsys, argv, words):
    assert main(["eval", "--episodes", "1", "--workers", "1", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1


def test_eval_flies_a_fitted_vehicle_file(tmp_path, capsys):
    from gcs.analysis.fit import vehicle_toml
    from mission.vehicle import VehicleParams

    f = tmp_path / "vehicle.toml"
    f.write_text(vehicle_toml(VehicleParams().variant(delay=0.05), "test"))
    out = _json(capsys, "--episodes", "2", "--workers", "1", "--vehicle", str(f))
    assert out["methods"]["swarmcap"]["episodes"] == 2
    assert out["methods"]["swarmcap"]["target_speed_mean_mps"] > 0


def test_ekf_wander_puts_px4s_estimator_error_in_the_loop(capsys):
    """--ekf-wander: each vehicle's velocity estimate wanders as PX4 SIH's EKF2 did, PX4
    flies on it and the mission sees it: the ring held around the game target wobbles
    more than on exact estimates (measured 0.08 against 0.02 m)."""
    from gcs.cli import build_parser
    from gcs.cli.analysis import _plan
    from mission.vehicle import EKF_WANDER_STD

    args = build_parser().parse_args(["eval", "--ekf-wander"])
    assert _plan(args).options.ekf_std == EKF_WANDER_STD
    base = ["--episodes", "4", "--workers", "1", "--hold", "10", "--seed", "3"]
    exact = _json(capsys, *base)["methods"]["swarmcap"]
    wander = _json(capsys, *base, "--ekf-wander")["methods"]["swarmcap"]
    assert exact["success_rate"] == wander["success_rate"] == 1.0
    assert wander["ring_wobble_rms_m"] > 2 * exact["ring_wobble_rms_m"], (exact, wander)


def test_ekf_position_sets_px4s_position_error_and_px4_refuses_what_it_cannot_fly(capsys):
    """--ekf-position: the positions the mission sees off as PX4 SIH's EKF2 placed them.
    --backend px4 flies PX4 itself: the simulator's vehicle, noise and plots are refused,
    as are swarms larger than PX4 SITL's own ports, each in one line (exit 2)."""
    from gcs.cli import build_parser, main
    from gcs.cli.analysis import _plan
    from mission.vehicle import EKF_POS_WANDER_STD

    args = build_parser().parse_args(["eval", "--ekf-position"])
    assert _plan(args).options.ekf_pos_std == EKF_POS_WANDER_STD
    for extra, why in ((["--robustness"], "--robustness: not with --backend px4"),
                       (["--noise", "0.01"], "--noise: not with --backend px4"),
                       (["--ekf-position"], "--ekf-position: not with --backend px4"),
                       (["--plots", "x"], "--plots: not with --backend px4"),
                       (["--pursuers", "10"], "--pursuers 10: --backend px4 flies at most 9"),
                       (["--speed-factor", "50"], "--speed-factor 50.0: must be in"),
                       (["--px4-dir", "/nonexistent"], "--backend px4: ")):
        assert main(["eval", "--backend", "px4", "--episodes", "1", *extra]) == 2, extra
        err = capsys.readouterr().err
        assert why in err and "Traceback" not in err, (extra, err)
