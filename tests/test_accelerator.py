"""The equilibrium accelerator in LIGGGHTS: verified with LIGGGHTS' own recomputed forces."""
from __future__ import annotations

import numpy as np
import pytest

from orchestrator.accelerator.equilibrium import Settings, solve
from tests.boxes import open_box, random_box

R = 0.79e-3


@pytest.fixture(scope="module")
def frictionless_box(tmp_path_factory):
    """120 frictionless balls under gravity, squeezed in an 8 mm box (overlaps ~7 % of R),
    after 1,000 damped steps: the contact network has stopped changing."""
    box = random_box(tmp_path_factory.mktemp("box"), 120, 8e-3, R, grow=1.1, gravity=9.81)
    box.dem.run(1000)
    yield box
    box.dem.lmp.close()


def test_random_packing_reaches_1e_6_in_liggghts(frictionless_box):
    """eq. 3.2 on a frictionless random packing: LIGGGHTS' own forces give ratio ≤ 1e-6."""
    box = frictionless_box
    x0 = box.dem.positions()
    acc = box.accelerator("eq3.2", trigger="paper", tolerance=1e-9, window=40)
    result = acc.relax(max_steps=1000)
    solves = [s for s in acc.stages if s["kind"] == "solve"]
    assert result["ratio"] <= 1e-6, acc.stages
    assert solves and solves[0]["ratio_before"] > 1e-6
    assert not solves[-1]["network_changed"]
    box.dem.set_positions(x0)


def test_paper_linear_network_converges_slower_than_exact_geometry(frictionless_box):
    """Same pulled state: one solve with the exact pair geometry vs the paper's linearised
    network (both verified in LIGGGHTS). The linear one leaves far more imbalance."""
    box = frictionless_box
    acc = box.accelerator("eq3.2")
    state = acc.pull()
    after = {}
    for geometric in (True, False):
        sol = solve(state.network, state.force, settings=Settings(geometric=geometric))
        acc.push(state, sol)
        after[geometric] = acc.measure()[0]
        box.dem.set_positions(state.x)
    assert after[True] < 1e-3 * after[False] < state.ratio


def pressed_ball(out, push: float, spin: float):
    """One ball pressed between a floor and a ceiling (x walls, overlaps δ0, friction 0.5),
    pushed along y by ``fix addforce`` (push × kn δ0) and twisted: spun at ``spin`` rad/s
    for 20 steps, so the tangential springs hold a torque. Returns (box, kn δ0)."""
    radius, kn, d0 = R, 2e5, 2e-6
    side = 6 * radius
    box = open_box(out, [2 * radius - 2 * d0, side, side], np.array([[radius - d0, side / 2, side / 2]]),
                   radius, kn=kn, kt=0.8 * kn, friction=0.5, damping=0.0)
    box.dem.set_angular_velocities(np.array([[0.3 * spin, 0.0, spin]]))
    box.dem.run(20)
    box.dem.lmp.commands(f"group pushed id 1\nfix push pushed addforce 0.0 {push * kn * d0!r} 0.0")
    return box, kn * d0


def test_eq31_balances_tangential_springs_and_torques_in_liggghts(tmp_path):
    """The ball can only be held by its tangential springs: a sideways force (held by
    translation, u_y = F/2kt) and the torque of the twisted springs (held by rotation).
    eq. 3.1's push, written into LIGGGHTS' contact history, leaves no unbalanced force or
    torque in LIGGGHTS' own recomputation: the signs of the rotation terms are LIGGGHTS'."""
    box, fn = pressed_ball(tmp_path, push=0.02, spin=2.0)
    acc = box.accelerator("eq3.1")
    state = acc.pull()
    assert state.ratio > 1e-3 and np.abs(state.torque).max() > 1e-3 * fn * R
    sol = solve(state.network, state.force, state.torque, Settings(rotations=True))
    assert sol.status == "converged" and sol.slipping == 0
    assert np.abs(sol.dtheta).max() > 0
    acc.push(state, sol)
    ratio, _ = acc.measure()
    assert ratio < 1e-9
    assert np.abs(box.dem.torques()).max() < 1e-9 * fn * R
    box.dem.lmp.close()


def test_network_changing_at_every_push_falls_back_to_dynamics(tmp_path):
    """A loose packing still falling: with a lenient trigger the solves start while contacts
    come and go. Pushes that change the contact set hand back to LIGGGHTS dynamics, pushes
    LIGGGHTS finds worse are undone; the run ends within its step limit, finite."""
    box = random_box(tmp_path, 100, 8e-3, R, grow=1.0, gravity=9.81)
    acc = box.accelerator("eq3.2", trigger="paper", tolerance=1e-9, window=8, trigger_fraction=0.5, max_pushes=3)
    result = acc.relax(max_steps=400)
    solves = [s for s in acc.stages if s["kind"] == "solve"]
    assert len(solves) >= 2
    assert any(s["network_changed"] or s["reverted"] for s in solves)
    assert not np.isnan(result["ratio"]) and result["steps"] <= 400 + 8
    assert np.all(np.isfinite(box.dem.positions()))
    box.dem.lmp.close()


def test_open_near_contact_closes_in_one_push(tmp_path):
    """Two balls pressed into a floor and a ceiling (overlaps 0.1 R), 0.05 R apart: the
    open pair is in the pulled network (LIGGGHTS' lists at grown radii), so the solve
    closes it. Three equal springs in series share the 0.15 R interference: each overlap
    is 0.05 R, and LIGGGHTS' recomputed forces are balanced."""
    length = 3.85 * R
    x = np.array([[0.9 * R, 2 * R, 2 * R], [length - 0.9 * R, 2 * R, 2 * R]])
    box = open_box(tmp_path, [length, 4 * R, 4 * R], x, R)
    acc = box.accelerator("eq3.2")
    state = acc.pull()
    net = state.network
    assert np.count_nonzero(~net.is_wall) == 1 and np.isclose(net.overlap[~net.is_wall][0], -0.05 * R, rtol=1e-9)
    sol = solve(net, state.force)
    acc.push(state, sol)
    ratio, _ = acc.measure()
    pairs, walls = acc.last
    assert ratio < 1e-9
    np.testing.assert_allclose(np.r_[pairs.overlap, walls.overlap], 0.05 * R, rtol=1e-9)
    box.dem.lmp.close()


def test_a_push_per_load_change_then_damped_dynamics(frictionless_box):
    """The default relaxation (trigger "push"): one network solve at its start, kept,
    takes the ratio down at least tenfold; damped dynamics then reach the tolerance in
    fewer LIGGGHTS steps than damped dynamics alone from the same state need."""
    box = frictionless_box
    x0 = box.dem.positions()
    acc = box.accelerator("eq3.2", tolerance=1e-5, check_every=20, geometric=True, push_newton=8)
    result = acc.relax(max_steps=4000)
    solves = [s for s in acc.stages if s["kind"] == "solve"]
    assert len(solves) == 1 and acc.stages[0]["kind"] == "solve" and not solves[0]["reverted"]
    assert solves[0]["ratio_after"] < 0.1 * solves[0]["ratio_before"], solves[0]
    assert solves[0]["symbolic"] == 1 and result["converged"], result
    box.dem.set_positions(x0)
    box.dem.set_velocities(np.zeros_like(x0))
    steps, ratio = 0, 1.0
    while ratio > 1e-5 and steps < 4000:
        box.dem.run(20)
        steps += 20
        ratio = acc.measure()[0]
    assert result["steps"] < steps, (result["steps"], steps)
    box.dem.set_positions(x0)


def test_pushes_the_network_cannot_make_are_skipped_then_retried(tmp_path):
    """A loose packing still falling under gravity, relaxed 20 times by a few steps with
    a tolerance it cannot reach: each relaxation would push, and no push can be made (the
    falling packing is a mechanism). After GIVE_UP such pushes in a row the relaxations
    skip theirs (stages of kind skipped), RETRY of them, then one push is tried again."""
    from orchestrator.accelerator.relax import GIVE_UP, RETRY

    box = random_box(tmp_path, 100, 8e-3, R, grow=1.0, gravity=9.81)
    acc = box.accelerator("eq3.2", tolerance=1e-12, check_every=5, push_newton=1)
    for _ in range(20):
        acc.relax(max_steps=5)
    kinds = [("made" if not s["reverted"] else "unmade") if s["kind"] == "solve" else s["kind"]
             for s in acc.stages if s["kind"] != "dynamics"]
    expected = ["unmade"] * GIVE_UP + ["skipped"] * RETRY + ["unmade"]
    assert kinds == (expected + ["skipped"] * 20)[:20], kinds
    box.dem.lmp.close()
