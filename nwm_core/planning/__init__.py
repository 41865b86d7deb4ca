"""Planning with the world model: CEM over planar actions, and NWM's trajectory metrics.

Evaluating plans (`nwm plan-eval`, its plots) is the evaluate application's (`nwm_core.evaluate.plan`).
"""

from nwm_core.planning.cem import MODES, PlanConfig, PlanResult, plan, plan_from_history, pooled_goal_distance, predict
from nwm_core.planning.metrics import ate, rpe
from nwm_core.planning.poses import compose_steps
from nwm_core.planning.samplers import KNOTS, PRIORS, ActionPrior
from nwm_core.planning.scoring import goal_distance

__all__ = [
    "MODES", "KNOTS", "PRIORS", "ActionPrior", "PlanConfig", "PlanResult",
    "ate", "compose_steps", "goal_distance", "plan", "plan_from_history", "pooled_goal_distance", "predict", "rpe",
]
