"""Policies over the dispatch process: the predict protocol, rollouts, rules, order replay."""

from agv_rl.policies.base import Policy, Rollout, rollout
from agv_rl.policies.replay import choice_for_orders, follow_orders
from agv_rl.policies.rules import RandomPolicy, RulePolicy, make_policy, rule_names, solve_with_rule

__all__ = [
    "Policy",
    "RandomPolicy",
    "Rollout",
    "RulePolicy",
    "choice_for_orders",
    "follow_orders",
    "make_policy",
    "rollout",
    "rule_names",
    "solve_with_rule",
]
