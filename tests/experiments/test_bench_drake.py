"""Drake baseline of the IK benchmark: its model equals the analytic chain, its IK is sound.

Drake is in the test extra, so these tests run in CI (no skip): a missing pydrake fails them.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from locoharv.errors import MissingExtraError
from locoharv.experiments import bench_drake, bench_peers
from locoharv.planning.dual_arm_ik import approach_pitch
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.kinematics import SerialChain, left_arm_chain, right_arm_chain

CHAINS = {"left_arm": left_arm_chain, "right_arm": right_arm_chain}


@pytest.mark.parametrize("arm", sorted(CHAINS))
def test_drake_fk_equals_analytic_fk(arm: str) -> None:
    chain = CHAINS[arm]()
    drake = bench_drake.build_drake_chain(chain)
    rng = np.random.default_rng(0)
    q = chain.lower + rng.random((50, chain.dof)) * (chain.upper - chain.lower)
    for qi in q:
        np.testing.assert_allclose(drake.fk(qi), chain.fk(qi), rtol=0.0, atol=1e-9)


def test_drake_plant_carries_the_chain_limits() -> None:
    chain = left_arm_chain()
    plant = bench_drake.build_drake_chain(chain).plant
    np.testing.assert_array_equal(plant.GetPositionLowerLimits(), chain.lower)
    np.testing.assert_array_equal(plant.GetPositionUpperLimits(), chain.upper)


def _near_target(chain: SerialChain, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A reachable target from a configuration a little away from q0."""
    q = q0 + np.array([0.15, -0.1, 0.2, -0.1][: chain.dof])
    X = chain.fk(q)
    return q, X[:3, 3], approach_pitch(X[:3, :3])


@pytest.mark.parametrize("arm", sorted(CHAINS))
def test_drake_solves_a_reachable_target_within_limits(arm: str) -> None:
    chain = CHAINS[arm]()
    q0 = np.array(dac.RIGHT_ARM_LEVEL_Q if arm == "right_arm" else (0.0, 0.3, -0.6, 0.3))
    _, p, pitch = _near_target(chain, q0)
    target_pitch = pitch if arm == "left_arm" else None
    out = bench_drake.drake_ik_benchmark(chain, p[None], q0, target_pitch, return_solutions=True)
    assert out["success_rate"] == 1.0
    q = out["q"][0]
    X = chain.fk(q)
    # Drake's box is ±0.1 mm per axis, so the error is at most √3 · 0.1 mm.
    assert np.linalg.norm(X[:3, 3] - p) <= np.sqrt(3) * 1e-4 + 1e-9
    assert chain.within_limits(q, tol=bench_drake.LIMIT_SLACK_RAD)
    if target_pitch is not None:
        assert abs(approach_pitch(X[:3, :3]) - target_pitch) <= 1e-3 + 1e-9


def test_benchmark_reports_its_keys_on_20_targets() -> None:
    chain = left_arm_chain()
    rng = np.random.default_rng(0)
    q, targets, pitch = bench_drake.sample_reachable_targets(chain, 20, rng)
    np.testing.assert_allclose(chain.fk(q)[:, :3, 3], targets)
    bent = np.array(bench_peers.BENT_STARTS[chain.name])
    out = bench_drake.drake_ik_benchmark(chain, targets, bent, pitch)
    for key in (
        "median_ms",
        "p95_ms",
        "solve_only_median_ms",
        "solve_only_p95_ms",
        "success_rate",
        "attempts_mean",
        "solver",
    ):
        assert key in out
    assert out["n_targets"] == 20
    json.dumps(out)  # what `locoharv bench planning --json` writes
    assert 0.0 < out["solve_only_median_ms"] <= out["median_ms"] <= out["p95_ms"]
    assert out["solve_only_median_ms"] <= out["solve_only_p95_ms"]
    assert 0.0 <= out["success_rate"] <= 1.0
    assert out["attempts_mean"] == 1.0  # no budget: one solve per target
    assert out["solver"] == "SNOPT"


def test_restarts_within_the_budget_recover_the_singular_start() -> None:
    # From the extended pose (all pitches zero, singular) SNOPT fails some targets; restarts
    # from random configurations within 20 ms must solve at least as many, each answer
    # checked with the analytic FK, and a target's time must stay near its budget.
    chain = left_arm_chain()
    _, targets, pitch = bench_drake.sample_reachable_targets(chain, 30, np.random.default_rng(2))
    extended = np.array(dac.LEFT_ARM.extended)
    once = bench_drake.drake_ik_benchmark(chain, targets, extended, pitch)
    again = bench_drake.drake_ik_benchmark(
        chain,
        targets,
        extended,
        pitch,
        budget_ms=20.0,
        rng=np.random.default_rng(0),
        return_solutions=True,
    )
    assert once["success_rate"] < 1.0, "the singular start no longer hurts SNOPT: pick another"
    assert again["success_rate"] > once["success_rate"]
    assert again["attempts_mean"] > 1.0
    assert np.max(again["times_ms"]) < 20.0 + 50.0  # one SNOPT solve past the budget at most
    for qk, p, th in zip(again["q"], targets, pitch):
        if np.isfinite(qk[0]):
            assert bench_peers.meets_target(chain, qk, p, float(th))


def test_per_target_starts_are_used_as_given() -> None:
    chain = right_arm_chain()
    rng = np.random.default_rng(4)
    _, targets, _ = bench_drake.sample_reachable_targets(chain, 3, rng)
    starts = rng.uniform(chain.lower, chain.upper, size=(3, chain.dof))
    out = bench_drake.drake_ik_benchmark(chain, targets, starts)
    assert out["n_targets"] == 3
    with pytest.raises(ValueError, match="q0 must have shape"):
        bench_drake.drake_ik_benchmark(chain, targets, starts[:2])


def test_left_arm_pitch_is_the_sum_of_its_pitch_joints() -> None:
    # The pitch the benchmark feeds Drake: +(q2 + q3 + q4) while the arm points forward of vertical.
    chain = left_arm_chain()
    rng = np.random.default_rng(1)
    q, _, pitch = bench_drake.sample_reachable_targets(chain, 200, rng)
    phi = q[:, 1:].sum(axis=1)
    forward = np.abs(phi) <= np.pi / 2
    np.testing.assert_allclose(pitch[forward], phi[forward], atol=1e-12)


def test_missing_drake_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    # A None entry makes the import raise ImportError, also for submodules imported before.
    for name in [m for m in sys.modules if m.split(".")[0] == "pydrake"] or ["pydrake"]:
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(MissingExtraError, match=r"locoharv\[bench\]"):
        bench_drake.drake_ik_benchmark(right_arm_chain(), np.zeros((1, 3)), np.zeros(3))
