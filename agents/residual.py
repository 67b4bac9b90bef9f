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

With ``gate_radius = r > 0`` the learned part fades inside the goal region,

    μ(o) = W·(g·h(o)) + c·g + A·u_h(o),      g = min(1, ‖goal(o)‖ / r),

(no free bias: ``c·g`` takes its place), so that at the goal centre the mean is ``A·u_h = 0`` and the
robot stops where the heuristic stops it. Without the gate a learned correction leaves a small offset
there, and the final distance is what the potential-based reward pays for.

``base="relay"`` starts from :class:`~agents.heuristic.RelayGoToGoal` instead (GoToGoal, with the rear
robot turning back as the swarm's link to the base when the swarm is near the edge of the safe set); it
reads the shield's estimate field, whose column the learner passes (``base_kwargs``).

The heuristic is the project's own ``act_array`` (numpy, on the observation rows), not a torch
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

from agents.heuristic import GOAL, GoToGoal, RelayGoToGoal

BASES = {"goto": GoToGoal, "relay": RelayGoToGoal}   # the heuristics a residual policy can start from


class _WithHeuristic(MlpExtractor):
    """SB3's MLP extractor whose actor latent is ``[h(o), u_h(o)]`` (the heuristic's action appended), or
    ``[g·h(o), u_h(o), g]`` with the goal gate ``g`` of the module docstring when ``gate_radius > 0``."""

    def __init__(self, feature_dim, net_arch, activation_fn, device, heuristic: GoToGoal | RelayGoToGoal,
                 gate_radius: float = 0.0) -> None:
        super().__init__(feature_dim, net_arch=net_arch, activation_fn=activation_fn, device=device)
        self.heuristic, self.gate_radius = heuristic, float(gate_radius)
        self.latent_dim_pi += 3 if self.gate_radius > 0 else 2

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        obs = features.detach().cpu().numpy().astype(np.float64)
        u_h = th.as_tensor(self.heuristic.act_array(obs), dtype=features.dtype, device=features.device)
        h = super().forward_actor(features)
        if self.gate_radius <= 0:
            return th.cat([h, u_h], dim=1)
        gate = th.clamp(features[:, GOAL].norm(dim=1, keepdim=True) / self.gate_radius, max=1.0)
        return th.cat([gate * h, u_h, gate], dim=1)


class ResidualPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` with the heuristic's action in the actor's head (module docstring).

    Args:
        k_u, k_w: the gains of the heuristic it starts from.
        gate_radius: r of the goal gate (module docstring); 0, the default, is no gate.
        base: the heuristic it starts from, ``"goto"`` (:class:`~agents.heuristic.GoToGoal`) or ``"relay"``
            (:class:`~agents.heuristic.RelayGoToGoal`).
        base_kwargs: more keyword arguments of that heuristic (``"relay"``: ``estimate_column`` and
            ``neighbours``, which the learner reads off its env; ``hold_below``, ``min_link``).
        *args, **kwargs: those of ``ActorCriticPolicy`` (SB3 passes the spaces and the schedule).
    """

    def __init__(self, *args, k_u: float = 1.0, k_w: float = 2.0, gate_radius: float = 0.0,
                 base: str = "goto", base_kwargs: dict | None = None, **kwargs) -> None:
        if not (np.isfinite(gate_radius) and gate_radius >= 0):
            raise ValueError(f"ResidualPolicy: gate_radius must be a finite number >= 0, got {gate_radius!r}")
        if base not in BASES:
            raise ValueError(f"ResidualPolicy: base must be one of {tuple(BASES)}, got {base!r}")
        self.k_u, self.k_w, self.gate_radius = float(k_u), float(k_w), float(gate_radius)
        self.base, self.base_kwargs = base, dict(base_kwargs or {})
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        heuristic = BASES[self.base](self.action_space, k_u=self.k_u, k_w=self.k_w, **self.base_kwargs)
        self.mlp_extractor = _WithHeuristic(self.features_dim, self.net_arch, self.activation_fn,
                                            self.device, heuristic, self.gate_radius)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        if self.gate_radius > 0:     # no free bias (c·g replaces it), and an optimizer over these parameters
            self.action_net = th.nn.Linear(self.mlp_extractor.latent_dim_pi, 2, bias=False)
            self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                                  **self.optimizer_kwargs)
        # start exactly at the heuristic: μ = 0·h + I·u_h (+ 0) (the optimizer holds these same tensors)
        u_h = slice(-3, -1) if self.gate_radius > 0 else slice(-2, None)
        with th.no_grad():
            w = self.action_net.weight
            w.zero_()
            w[:, u_h] = th.eye(2, dtype=w.dtype)
            if self.action_net.bias is not None:
                self.action_net.bias.zero_()

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "k_u": self.k_u, "k_w": self.k_w,
                "gate_radius": self.gate_radius, "base": self.base, "base_kwargs": self.base_kwargs}
