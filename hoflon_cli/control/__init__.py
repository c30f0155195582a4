"""Online phase: the HOFLON decision and controller, its solvers, the IQL wrapper, the oracle.

Light to import: torch and xgboost are only imported by the models handed in.
"""

from hoflon_cli.control.config import (
    BatchedSolverConfig,
    ControlConfig,
    PortfolioConfig,
    Weights,
    control_config_from_dict,
)
from hoflon_cli.control.controller import STEP_LOG_COLUMNS, HoflonController
from hoflon_cli.control.decision import Decision, DecisionMaker, DecisionState, objective_scales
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
    "Decision",
    "DecisionMaker",
    "DecisionState",
    "HoflonController",
    "IQLController",
    "Objective",
    "ObjectiveScales",
    "ObjectiveTerms",
    "PortfolioConfig",
    "PortfolioSolver",
    "STEP_LOG_COLUMNS",
    "Weights",
    "control_config_from_dict",
    "critic_action_knots",
    "make_solver",
    "objective_scales",
    "objective_terms",
]
