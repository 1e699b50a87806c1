"""The IK peers of ``locoharv bench planning``: each is wired to the same problems, its answers
are judged by the analytic FK, and its model is the analytic chain."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from locoharv.cli import main
from locoharv.experiments import bench_peers, bench_peers_mink, bench_peers_tracik
from locoharv.planning.dual_arm_ik import approach_pitch
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.kinematics import SerialChain, left_arm_chain, right_arm_chain

CHAINS = {"left_arm": left_arm_chain, "right_arm": right_arm_chain}


def _cases(n: int, seed: int = 0) -> dict[str, list[bench_peers.IkCase]]:
    """``n`` targets per arm, both start kinds, as ``bench planning`` builds them."""
    rng = np.random.default_rng(seed)
    cases: dict[str, list[bench_peers.IkCase]] = {"bent": [], "random": []}
    for arm, make in sorted(CHAINS.items()):
        chain = make()
        q = rng.uniform(chain.lower, chain.upper, size=(n, chain.dof))
        for kind, case in bench_peers.make_cases(chain, q, arm == "left_arm", rng).items():
            cases[kind].append(case)
    return cases


def _assert_solutions_meet_targets(case: bench_peers.IkCase, run: bench_peers.IkRun) -> int:
    """Every returned q meets its target by the analytic FK; returns how many came back."""
    returned = 0
    for k in range(case.n):
        if np.isnan(run.q[k, 0]):
            continue
        returned += 1
        X = case.chain.fk(run.q[k])
        assert np.linalg.norm(X[:3, 3] - case.positions[k]) <= 1e-3
        if case.pitches is not None:
            assert abs(approach_pitch(X[:3, :3]) - case.pitches[k]) <= np.radians(1.0)
        assert case.chain.within_limits(run.q[k], tol=bench_peers.LIMIT_SLACK_RAD)
    return returned


def _position_sigma_min(chain: SerialChain, q: np.ndarray) -> float:
    return float(np.linalg.svd(chain.jacobian(q)[:3], compute_uv=False)[-1])


# --- the shared problems ----------------------------------------------------------------------


@pytest.mark.parametrize("arm", sorted(CHAINS))
def test_bent_start_is_bent_and_the_extended_pose_is_singular(arm: str) -> None:
    chain = CHAINS[arm]()
    bent = np.array(bench_peers.BENT_STARTS[arm])
    extended = np.array((dac.LEFT_ARM if arm == "left_arm" else dac.RIGHT_ARM).extended)
    assert chain.within_limits(bent)
    assert np.all(np.abs(bent[1:]) >= 0.4), "a pitch joint of the bent start is near zero"
    assert _position_sigma_min(chain, extended) < 1e-9  # the old start: singular
    assert _position_sigma_min(chain, bent) > 0.03  # [m]


def test_cases_share_targets_and_give_each_kind_its_starts() -> None:
    cases = _cases(30)
    for bent, random in zip(cases["bent"], cases["random"]):
        chain = bent.chain
        np.testing.assert_array_equal(bent.positions, random.positions)
        np.testing.assert_allclose(bent.poses[:, :3, 3], bent.positions)
        np.testing.assert_array_equal(
            bent.starts, np.tile(bench_peers.BENT_STARTS[chain.name], (30, 1))
        )
        assert np.all(chain.within_limits(random.starts))
        assert len(np.unique(random.starts[:, 0])) == 30  # one start per target
        assert (bent.pitches is None) == (chain.name == "right_arm")


def test_meets_target_rejects_no_answer_a_miss_and_a_limit_violation() -> None:
    chain = left_arm_chain()
    q = np.array(bench_peers.BENT_STARTS["left_arm"])
    X = chain.fk(q)
    p, pitch = X[:3, 3], approach_pitch(X[:3, :3])
    assert bench_peers.meets_target(chain, q, p, pitch)
    assert not bench_peers.meets_target(chain, np.full(chain.dof, np.nan), p, pitch)
    assert not bench_peers.meets_target(chain, q, p + np.array([0.0, 0.0, 1.5e-3]), pitch)
    assert not bench_peers.meets_target(chain, q, p, pitch + np.radians(1.5))
    beyond = chain.upper + 1e-3
    Xb = chain.fk(beyond)
    assert not bench_peers.meets_target(chain, beyond, Xb[:3, 3], approach_pitch(Xb[:3, :3]))


# --- mink -------------------------------------------------------------------------------------


@pytest.mark.parametrize("arm", sorted(CHAINS))
def test_mink_model_fk_equals_analytic_fk(arm: str) -> None:
    chain = CHAINS[arm]()
    model = bench_peers_mink.chain_model(chain)
    data = mujoco.MjData(model)
    site = model.site(bench_peers_mink.TOOL_SITE).id
    np.testing.assert_array_equal(model.jnt_range, np.column_stack([chain.lower, chain.upper]))
    for q in np.random.default_rng(0).uniform(chain.lower, chain.upper, size=(30, chain.dof)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        X = chain.fk(q)
        np.testing.assert_allclose(data.site_xpos[site], X[:3, 3], atol=1e-12)
        np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3), X[:3, :3], atol=1e-12)


def test_mink_answers_meet_their_targets_by_our_fk() -> None:
    cases = _cases(8)
    for case in cases["bent"] + cases["random"]:
        arm = bench_peers_mink.MinkArm(case.chain)
        run = arm.run(case, 20.0, np.random.default_rng(0))
        returned = _assert_solutions_meet_targets(case, run)
        assert returned >= case.n // 2, f"{case.chain.name} {case.start_kind}: {returned}"
        assert np.all(run.solve_only_ms <= run.build_solve_ms)


def test_mink_keeps_to_its_budget_and_restarts() -> None:
    # From the singular extended pose with a 5 ms budget: each target ends within about one
    # more step of the budget, and some start gets stuck and is restarted.
    left = _cases(8)["bent"][0]
    chain = left.chain
    extended = np.tile(np.array(dac.LEFT_ARM.extended), (left.n, 1))
    case = bench_peers.IkCase(chain, left.positions, left.pitches, left.poses, extended, "x")
    run = bench_peers_mink.MinkArm(chain).run(case, 5.0, np.random.default_rng(0))
    assert np.all(run.build_solve_ms < 5.0 + 5.0)
    assert np.all(run.attempts >= 1)
    _assert_solutions_meet_targets(case, run)


# --- TRAC-IK ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def twin_urdf() -> str:
    return bench_peers_tracik.twin_urdf()


@pytest.mark.parametrize("arm", sorted(CHAINS))
def test_tracik_chain_of_the_twin_urdf_is_the_analytic_chain(twin_urdf: str, arm: str) -> None:
    chain = CHAINS[arm]()
    tracik = bench_peers_tracik.TracIkArm(chain, twin_urdf, 5.0)
    lower = np.array(bench_peers_tracik._pytracik().get_joint_lower_bounds(tracik.solver))
    upper = np.array(bench_peers_tracik._pytracik().get_joint_upper_bounds(tracik.solver))
    np.testing.assert_allclose(lower, chain.lower, atol=bench_peers.LIMIT_SLACK_RAD)
    np.testing.assert_allclose(upper, chain.upper, atol=bench_peers.LIMIT_SLACK_RAD)
    for q in np.random.default_rng(1).uniform(chain.lower, chain.upper, size=(30, chain.dof)):
        np.testing.assert_allclose(tracik.fk(q), chain.fk(q), atol=1e-9)


def test_tracik_answers_meet_their_targets_by_our_fk(twin_urdf: str) -> None:
    cases = _cases(10)
    for case in cases["bent"] + cases["random"]:
        tracik = bench_peers_tracik.TracIkArm(case.chain, twin_urdf, 20.0)
        run = tracik.run(case)
        assert _assert_solutions_meet_targets(case, run) >= case.n - 1


# --- the comparison ---------------------------------------------------------------------------


def test_every_peer_runs_on_the_same_problems_and_the_report_adds_up() -> None:
    cases = _cases(4)
    report = bench_peers.compare_ik_peers(cases, budget_ms=10.0, seed=3)
    json.dumps(report)  # what `locoharv bench planning --json` writes
    assert [p["name"] for p in report["peers"]] == list(bench_peers.PEERS)
    ours = report["ours"]
    for kind in ("bent", "random"):
        assert ours[kind]["success_rate"] == 1.0
        assert ours[kind]["n_targets"] == 8
    for peer in report["peers"]:
        assert peer["available"], peer.get("reason")  # CI installs every peer: none skipped
        assert peer["version"]
        for kind in ("bent", "random"):
            s = peer[kind]
            assert s["n_targets"] == 8
            assert 0.0 <= s["success_rate"] <= 1.0
            assert 0.0 < s["solve_only_median_ms"] <= s["build_solve_median_ms"]
            assert s["build_solve_median_ms"] <= s["build_solve_p95_ms"]
            assert s["ratio_build_solve"] == pytest.approx(
                s["build_solve_median_ms"] / ours[kind]["build_solve_median_ms"]
            )
            assert s["ours_ahead"]["success"] == (ours[kind]["success_rate"] >= s["success_rate"])
        assert peer["ours_ahead"] == (not peer["where_not_ahead"])
    tracik = next(p for p in report["peers"] if p["name"] == "tracik")
    assert np.isnan(tracik["bent"]["higher_cost_rate"])  # full-pose targets: not counted
    rows = bench_peers.peer_rows(
        {"peer_problems": {**report, "ours": ours}, "peers": report["peers"]}
    )
    assert len(rows) == 2 * (1 + len(bench_peers.PEERS))
    assert all(len(r) == len(bench_peers.PEER_COLUMNS) for r in rows)
    assert "not compared" in report["vamp"]


def test_a_missing_peer_is_reported_unavailable_with_its_extra(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(sys.modules, "mink", None)
    report = bench_peers.compare_ik_peers(_cases(2), peers=("mink",), budget_ms=5.0)
    (peer,) = report["peers"]
    assert not peer["available"]
    assert "locoharv[bench]" in peer["reason"]
    notes = bench_peers.peer_notes({**report, "peers": report["peers"]})
    assert any("unavailable" in line for line in notes)


def test_cli_refuses_an_unknown_peer_before_any_work(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("work started despite bad input")

    monkeypatch.setattr("locoharv.experiments.bench_planning.benchmark_planning", refuse)
    assert main(["bench", "planning", "--peers", "drake,ipopt"]) != 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "ipopt" in err[0] and "tracik" in err[0], err


@pytest.mark.slow
def test_bench_planning_reports_the_peers_in_its_table_and_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    argv = ["bench", "planning", "--targets", "12", "--nbv-targets", "5"]
    assert main([*argv, "--peers", "drake,tracik", "--ik-budget-ms", "10", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert [p["name"] for p in result["peers"]] == ["drake", "tracik"]
    problems = result["peer_problems"]
    assert problems["budget_ms"] == 10.0
    assert problems["ours"]["bent"]["n_targets"] == 12
    drake = result["peers"][0]
    assert result["drake_ik"]["success_rate"] == drake["bent"]["success_rate"]
    assert result["speedup_vs_drake"] == drake["bent"]["ratio_build_solve"]
    assert {"ik", "ik_without_collision_check", "dual_arm_plan", "vamp"} <= set(result)
    shown = capsys.readouterr().out
    assert "IK peers" in shown and "tracik 0.0" in shown and "VAMP" in shown
