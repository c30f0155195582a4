"""Online phase: the HOFLON controller, its solvers, the IQL wrapper and closed-loop evaluation.

Light to import: torch and xgboost are only imported by the models handed in.
"""

from hoflon_cli.control.closed_loop import (
    EVALUATION_SPAWN_KEY,
    VALIDATION_SPAWN_KEY,
    Rollout,
    episode_seeds,
    evaluate,
)
from hoflon_cli.control.config import (
    BatchedSolverConfig,
    ControlConfig,
    PortfolioConfig,
    Weights,
    control_config_from_dict,
)
from hoflon_cli.control.controller import STEP_LOG_COLUMNS, HoflonController, objective_scales
from hoflon_cli.control.iql_policy import IQLController
from hoflon_cli.control.objective import (
    Objective,
    ObjectiveScales,
    ObjectiveTerms,
    critic_action_knots,
    objective_terms,
)
from hoflon_cli.control.solvers import BatchedSolver, PortfolioSolver, make_solver

__all__ = [
    "BatchedSolver",
    "BatchedSolverConfig",
    "ControlConfig",
    "EVALUATION_SPAWN_KEY",
    "HoflonController",
    "IQLController",
    "Objective",
    "ObjectiveScales",
    "ObjectiveTerms",
    "PortfolioConfig",
    "PortfolioSolver",
    "Rollout",
    "STEP_LOG_COLUMNS",
    "VALIDATION_SPAWN_KEY",
    "Weights",
    "control_config_from_dict",
    "critic_action_knots",
    "episode_seeds",
    "evaluate",
    "make_solver",
    "objective_scales",
    "objective_terms",
]
