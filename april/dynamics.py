"""The old home of the GP and the imagined-episode env, split along its seam (issue 25):
:mod:`april.gp` (the GP dynamics model D̂, the linear baseline, NLPD and RMSE) and
:mod:`april.model_env` (:class:`~april.model_env.ModelEnv`, imagined episodes through D̂).

Kept only so that ``april/bench/gp.py`` and ``server/viewer`` (edited by others) keep importing
while they move to the new names; nothing in ``april/`` outside them, nor ``tests/``, imports it.
"""

from april.gp import GPDynamics, LinearDynamics, check_transitions, gaussian_nlpd, rmse
from april.model_env import ModelEnv

__all__ = ["GPDynamics", "LinearDynamics", "ModelEnv", "check_transitions", "gaussian_nlpd", "rmse"]
