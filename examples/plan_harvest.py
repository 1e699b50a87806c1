"""Plan the next-best view and the whole harvest for a fruit pose, on the robot alone.

python examples/plan_harvest.py
"""

import numpy as np

from locoharv.planning.planner import TriManualPlanner
from locoharv.planning.scene import PlanningScene
from locoharv.planning.sequence import FruitTarget
from locoharv.robot import arm_chain, robot_spec
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc

planner = TriManualPlanner(robot_spec().compile())
scene = PlanningScene(
    arms={"spot_arm": sc.ARM_READY_Q, "left_arm": dac.LEFT_ARM.folded,
          "right_arm": dac.RIGHT_ARM.folded},
    X_WB=np.eye(4),
)  # fmt: skip
fruit_B = np.array([1.0, 0.0, 0.55])  # a fruit hanging 1 m ahead of the body [m]
view = planner.plan_view(scene, fruit_B, fruit_axis_B=(0.0, 0.0, 1.0))
X_MB = np.linalg.inv(arm_chain("spot_arm").fk(view.nbv.q))  # body -> dual-arm mount
fruit_M = FruitTarget(X_MB[:3, :3] @ fruit_B + X_MB[:3, 3], X_MB[:3, 2], 0.10)
plan = planner.plan_harvest(view.scene, fruit_M)
print(f"view: {view.trajectory.duration:.1f} s of Spot arm motion")
for step in plan.steps:
    print(f"{step.start_time_s:5.1f} s  {step.step.name}")
print(f"harvest sequence: {plan.duration_s:.1f} s")
