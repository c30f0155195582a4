"""Policies: the historical behaviour PI and a constant policy (the protocol in ``base``)."""

from hoflon_cli.policies.base import Policy
from hoflon_cli.policies.constant import ConstantPolicy
from hoflon_cli.policies.pi import AfterBehaviourDraws, PIPolicy

__all__ = ["AfterBehaviourDraws", "ConstantPolicy", "PIPolicy", "Policy"]
