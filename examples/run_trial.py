"""Run one harvest trial in the twin from Python and print what happened.

    python examples/run_trial.py [SCENE] [SEED]

The same trial as ``locoharv harvest --scene SCENE --trials 1 --seed SEED`` (its trial 0).
"""

import sys

from locoharv.experiments.trial import TrialConfig, run_trial
from locoharv.sim.scene import load_scene

scene = sys.argv[1] if len(sys.argv) > 1 else "lab"
seed = int(sys.argv[2]) if len(sys.argv) > 2 else 1
config = TrialConfig(scene=scene, perception=load_scene(scene).perception)
result = run_trial(config, seed=seed, trial=0)
for entry in result.log:
    if entry["event"] in ("enter", "outcome", "truth"):
        print(f"{entry['time']:6.2f} s  {entry['state']:<15} {entry['message']}")
print(
    f"outcome: {result.outcome.value}; cycle {result.cycle_time_s or float('nan'):.1f} s; "
    f"{result.sim_time_s:.0f} s simulated in {result.wall_time_s:.0f} s"
)
