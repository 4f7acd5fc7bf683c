"""Short closed loops with the paper-faithful solver (``baseline``, IPOPT): the CBF keeps a vehicle
out of an obstacle on its path. (``test_rti.py`` beside this file flies the fast path past an obstacle.)

The second test is the control experiment: the same run without s_h ≥ 0 (and without the
safety filter, which would otherwise catch it) goes into the obstacle, so the first test's
clearance check is one that can fail.
"""

from __future__ import annotations

from tests.support.closed_loop import OBSTACLE, OBSTACLE_RADIUS, fly, head_on_mission


def test_cbf_keeps_vehicle_out_of_obstacle_on_its_path() -> None:
    clearance, final_x, _ = fly(head_on_mission())
    assert clearance >= 0.0, f"the vehicle entered the obstacle's safety sphere (clearance {clearance:.3f} m)"
    # It went around, not merely stopped in front: it is past the obstacle at the end.
    assert final_x > OBSTACLE[0] + OBSTACLE_RADIUS


def test_without_nonnegative_decay_slack_the_vehicle_collides() -> None:
    clearance, _, _ = fly(head_on_mission(safety_filter=False), cbf_slack_nonnegative=False)
    assert clearance < 0.0, (
        "without s_h ≥ 0 the CBF no longer guarantees safety; this run was expected to enter the "
        f"obstacle's safety sphere, but kept clearance {clearance:.3f} m"
    )
