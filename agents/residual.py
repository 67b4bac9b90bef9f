"""A residual policy: PPO learns a correction on top of the paper's heuristic.

``ResidualPolicy`` is SB3's ``ActorCriticPolicy`` whose actor sees, next to its hidden layer, the
heuristic's action ``u_h = GoToGoal(o)`` computed from the same local observation ``o``; the Gaussian's
mean is the usual linear head over both,

    μ(o) = W·h(o) + A·u_h(o) + b,      with W = 0, A = I, b = 0 at the start,

so the untrained policy *is* :class:`~agents.heuristic.GoToGoal` (its deterministic action equals the
heuristic's, to float32 rounding) and PPO only has to learn where to depart from it: where the shield
stops a robot, which robot keeps the link, how hard to turn. This is residual RL (Johannink et al., 2019;
Silver et al., 2018), the usual way to make a learner start from a working controller instead of from
noise. The critic is SB3's, unchanged; the heuristic has no parameters and gets no gradient.

The heuristic is the project's own ``GoToGoal.act_array`` (numpy, on the observation rows), not a torch
re-implementation: one formula, one place. The model saves and loads as any PPO zip
(``PPO.load`` rebuilds the policy from this importable class), so :class:`agents.SB3Policy`,
``scripts/evaluate.py`` and the benchmark use it unchanged. The heuristic reads the goal from the
observation, so the policy must see the env's own observations: wrapping the env in SB3's
``VecNormalize`` would feed it scaled ones.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import MlpExtractor

from agents.heuristic import GoToGoal


class _WithHeuristic(MlpExtractor):
    """SB3's MLP extractor whose actor latent is ``[h(o), u_h(o)]`` (the heuristic's action appended)."""

    def __init__(self, feature_dim, net_arch, activation_fn, device, heuristic: GoToGoal) -> None:
        super().__init__(feature_dim, net_arch=net_arch, activation_fn=activation_fn, device=device)
        self.heuristic = heuristic
        self.latent_dim_pi += 2

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        obs = features.detach().cpu().numpy().astype(np.float64)
        u_h = th.as_tensor(self.heuristic.act_array(obs), dtype=features.dtype, device=features.device)
        return th.cat([super().forward_actor(features), u_h], dim=1)


class ResidualPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` with the heuristic's action in the actor's head (module docstring).

    Args:
        k_u, k_w: the :class:`~agents.heuristic.GoToGoal` gains of the heuristic it starts from.
        *args, **kwargs: those of ``ActorCriticPolicy`` (SB3 passes the spaces and the schedule).
    """

    def __init__(self, *args, k_u: float = 1.0, k_w: float = 2.0, **kwargs) -> None:
        self.k_u, self.k_w = float(k_u), float(k_w)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        heuristic = GoToGoal(self.action_space, k_u=self.k_u, k_w=self.k_w)
        self.mlp_extractor = _WithHeuristic(self.features_dim, self.net_arch, self.activation_fn,
                                            self.device, heuristic)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        # start exactly at the heuristic: μ = 0·h + I·u_h + 0 (the optimizer holds these same tensors)
        with th.no_grad():
            w = self.action_net.weight
            w.zero_()
            w[:, -2:] = th.eye(2, dtype=w.dtype)
            self.action_net.bias.zero_()

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "k_u": self.k_u, "k_w": self.k_w}
