"""``[control] manifold_pass``: which lean AAE pass the decision scores φ_lat with.

"torch" must choose the actions hoflon chose when φ_lat came from the networks' module calls;
"numpy" scores without torch and may differ by float32 rounding. Toy store models, a few short
closed-loop episodes (small profile).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.controller import HoflonController
from hoflon_cli.control.decision import DecisionMaker
from hoflon_cli.errors import ConfigError
from hoflon_cli.evaluate.closed_loop import evaluate


class ModuleCalls:
    """The toy AAE as hoflon scored it before the lean passes: scaler and nn.Module calls."""

    def __init__(self, aae: Any) -> None:
        self.aae = aae
        self.features = aae.features
        self.phi_stats_ = aae.phi_stats_

    def reconstruction_error(self, X: np.ndarray, space: str = "raw") -> np.ndarray:
        import torch

        model = self.aae
        scaled = model.scaler_.transform(X)
        with torch.inference_mode():
            inputs = torch.from_numpy(scaled.astype(np.float32))
            recon = model.networks_["decoder"](model.networks_["encoder"](inputs))
        recon = recon.numpy().astype(np.float64)
        if space == "scaled":
            return np.mean((recon - scaled) ** 2, axis=1)
        return np.mean((model.scaler_.inverse_transform(recon) - X) ** 2, axis=1)


def _actions(toy: Any, aae: Any, config: ControlConfig) -> np.ndarray:
    plant = toy.plant
    controller = HoflonController(plant, toy.critic, aae, config)
    rollout = evaluate(plant, controller, 2, 0, n_steps=8, purpose="validation")
    return rollout.frame[list(plant.spec.action_names)].to_numpy()


@pytest.mark.parametrize("name", ["poly", "paper"])
def test_the_torch_pass_chooses_the_actions_of_the_module_calls(name: str, toy: Any) -> None:
    config = load_config(ControlConfig, toy[name].plant, "control", profile="small")
    assert config.manifold_pass == "torch"  # the default keeps the former actions
    before = _actions(toy[name], ModuleCalls(toy[name].aae), config)
    np.testing.assert_array_equal(_actions(toy[name], toy[name].aae, config), before)
    lean = _actions(toy[name], toy[name].aae, replace(config, manifold_pass="numpy"))
    assert lean.shape == before.shape and np.isfinite(lean).all()


def test_the_decision_scores_with_the_configured_pass(toy: Any) -> None:
    plant, critic, aae = toy["poly"].plant, toy["poly"].critic, toy["poly"].aae
    config = load_config(ControlConfig, plant, "control", profile="small")
    for kind in ("torch", "numpy"):
        decision = DecisionMaker(plant, critic, aae, replace(config, manifold_pass=kind))
        assert decision.objective.aae.scoring == kind
    assert aae.scoring == "torch"  # the caller's model is left as it was
    with pytest.raises(ConfigError, match="manifold_pass"):
        replace(config, manifold_pass="onnx")
