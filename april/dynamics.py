"""The old home of the GP and the imagined-episode env, split along its seam (issue 25):
:mod:`april.gp` (the GP dynamics model D̂, the linear baseline, NLPD and RMSE) and
:mod:`april.model_env` (:class:`~april.model_env.ModelEnv`, imagined episodes through D̂).

Kept only so that ``april/bench/gp.py``, ``server/viewer/app.py`` and ``benchmarks/viewer_demo.py``
(edited by others) keep importing while they move to the new names; nothing else in ``april/``, nor
``tests/``, imports it. Delete it once they have.
"""

from april.gp import GPDynamics, LinearDynamics, check_transitions, gaussian_nlpd, rmse
from april.model_env import ModelEnv

__all__ = ["GPDynamics", "LinearDynamics", "ModelEnv", "check_transitions", "gaussian_nlpd", "rmse"]
