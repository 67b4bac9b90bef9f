"""A native TorchRL env over the batched core: ``E`` swarm copies as one ``EnvBase`` with ``batch_size=[E]``.

:class:`SwarmTorchRLEnv` is a thin adapter over :class:`agents.vec_env.SwarmVecEnv` (the batched world and
:class:`ccbf_marl.shield_core.ShieldCore`; the same step, the same observations, rewards and shield): it
only turns arrays into tensors and back. No per-agent dicts are built, which is where its speed over
``PettingZooWrapper(CCBFShield(env))`` comes from (``python scripts/bench_libraries.py``).

Its keys are those of TorchRL's ``PettingZooWrapper`` over the shielded dict env, so code written for one
runs on the other: the group ``"robot"`` holds ``observation`` ``(E, n, D)``, ``action`` ``(E, n, 2)``,
``reward`` ``(E, n, 1)``, ``done``/``terminated``/``truncated`` ``(E, n, 1)`` and ``info``, and the root
holds ``done``/``terminated``/``truncated`` ``(E, 1)``. ``("robot", "info")`` holds, per robot and
after every step (and at reset, with zero actions): ``cost`` (the copy's, Safety-Gymnasium's key),
``shield_barrier_true`` (the copy's B(x), for logging), ``shield_barrier_estimate`` (the robot's own,
after the consensus update), ``shield_intervened`` (bool), ``shield_delta_u``, ``shield_status`` (int64,
names in :data:`ccbf_marl.STATUS_NAMES`), ``shield_fallback`` (bool), ``shield_action_nominal`` and
``shield_action_filtered`` ``(2,)``. Unlike ``PettingZooWrapper``, which casts every info to float32, the
flags are bool and the status int64. The batched core has no robot failures or lossy channel, so the
dict shield's ``shield_links_lost`` and ``shield_message_age`` (always 0 here) are left out.

Episodes end by time only (``truncated``; ``terminated`` stays False). The env does not reset itself: a
collector (or ``env.rollout``) resets the copies whose ``done`` is set, through ``"_reset"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from agents.vec_env import SwarmVecEnv
from ccbf_marl.solvers import STATUS_NAMES, is_fallback
from ccbf_marl.validation import as_action_array

GROUP = "robot"


class SwarmTorchRLEnv(EnvBase):
    """``n_envs`` shielded swarm copies as one TorchRL env (module docstring).

    Args:
        n_envs: E, the batch size: swarm copies stepped together.
        shield: ``"sampled"``, ``"continuous"`` or ``"off"`` (the shield's mode; the shield's fields are in
            the observation in every mode).
        device: where the tensors go (the simulation runs on the CPU in numpy/numba).
        gamma, k_L, intervention_penalty, seed, backend: as in :class:`agents.vec_env.SwarmVecEnv`.
        **env_config: keywords of ``swarm_comm_v0`` (``n_robots``, ``comm_model``, ``max_cycles``, …).
    """

    def __init__(self, n_envs: int = 32, shield: str = "sampled", device: str | torch.device = "cpu",
                 gamma: float = 5.0, k_L: float = 5.0, intervention_penalty: float = 0.0,
                 seed: int | None = None, backend: str | None = None, **env_config: Any) -> None:
        self.vec = SwarmVecEnv(n_envs, shield=shield, gamma=gamma, k_L=k_L,
                               intervention_penalty=intervention_penalty, seed=seed, backend=backend,
                               **env_config)
        v = self.vec
        self.n_robots, self.n_envs, self.shield_mode = v.n_robots, v.n_copies, v.shield_mode
        super().__init__(device=device, batch_size=torch.Size([self.n_envs]))
        self._make_specs()

    def __str__(self) -> str:
        return f"SwarmTorchRLEnv<{self.vec}>"

    def _make_specs(self) -> None:
        E, n, dev = self.n_envs, self.n_robots, self.device
        rows = (E, n)

        def box(space):   # a gymnasium Box, repeated for every robot of every copy
            low = torch.as_tensor(space.low, device=dev).expand(*rows, *space.shape)
            high = torch.as_tensor(space.high, device=dev).expand(*rows, *space.shape)
            return Bounded(low=low, high=high, shape=(*rows, *space.shape), dtype=torch.float32, device=dev)

        def real(*tail):
            return Unbounded(shape=(*rows, *tail), dtype=torch.float32, device=dev)

        def flag(*shape):
            return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

        info = Composite(
            cost=real(), shield_barrier_true=real(), shield_barrier_estimate=real(),
            shield_intervened=flag(*rows), shield_delta_u=real(),
            shield_status=Categorical(len(STATUS_NAMES), shape=rows, dtype=torch.int64, device=dev),
            shield_fallback=flag(*rows), shield_action_nominal=real(2), shield_action_filtered=real(2),
            shape=rows, device=dev)
        self.full_observation_spec = Composite(
            {GROUP: Composite(observation=box(self.vec.observation_space), info=info, shape=rows,
                              device=dev)}, shape=(E,), device=dev)
        self.full_action_spec = Composite(
            {GROUP: Composite(action=box(self.vec.action_space), shape=rows, device=dev)}, shape=(E,),
            device=dev)
        self.full_reward_spec = Composite(
            {GROUP: Composite(reward=real(1), shape=rows, device=dev)}, shape=(E,), device=dev)
        ends = ("done", "terminated", "truncated")
        self.full_done_spec = Composite(
            {**{k: flag(E, 1) for k in ends},
             GROUP: Composite({k: flag(*rows, 1) for k in ends}, shape=rows, device=dev)},
            shape=(E,), device=dev)

    # -- EnvBase -------------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self.vec.seed(seed)     # taken by the next full reset

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        which = self._reset_mask(tensordict)
        if which is None or which.all() or not self.vec.world.started:
            obs = self.vec.reset()
        else:
            obs = self.vec.reset_copies(which)
        u = np.zeros((self.vec.num_envs, 2))
        est = self.vec.core.estimates
        zeros = np.zeros(self.vec.num_envs, dtype=bool)
        return self._pack(obs, None, self._cost(), est, zeros, np.zeros(self.vec.num_envs),
                          np.zeros(self.vec.num_envs, dtype=np.int64), zeros, u, u)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        # its own dtype, not cast first: a bool or complex action is refused by the validator, not made 1.0
        u = as_action_array(action.detach().cpu().numpy(), "SwarmTorchRLEnv: the robots' action",
                            (self.n_envs, self.n_robots, 2)).reshape(self.vec.num_envs, 2)
        obs, reward, cost, _, res = self.vec.step_copies(u)
        return self._pack(obs, reward, cost, self.vec.core.estimates, res.intervened, res.delta, res.status,
                          is_fallback(res.status), u, res.u)

    # -- arrays to tensors ---------------------------------------------------------------------------
    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """The copies to reset: the root ``"_reset"`` or any robot's ``("robot", "_reset")``; None = all."""
        if tensordict is None:
            return None
        masks = [tensordict.get(key).reshape(self.n_envs, -1).any(-1)
                 for key in ("_reset", (GROUP, "_reset")) if key in tensordict.keys(True)]
        if not masks:
            return None
        return torch.stack(masks).any(0).cpu().numpy()

    def _cost(self) -> np.ndarray:
        return 1.0 - self.vec.world.requirement_met().astype(np.float64)

    def _pack(self, obs, reward, cost, est, intervened, delta, status, fallback, u_nom, u) -> TensorDict:
        E, n, dev = self.n_envs, self.n_robots, self.device

        def t(a, dtype=torch.float32, *tail):
            return torch.as_tensor(np.asarray(a).reshape(E, n, *tail), dtype=dtype, device=dev)

        per_copy = np.repeat   # a copy's value, repeated for each of its robots
        b = self.vec.world.barrier_values()
        info = {"cost": t(per_copy(cost, n)), "shield_barrier_true": t(per_copy(b, n)),
                "shield_barrier_estimate": t(est), "shield_intervened": t(intervened, torch.bool),
                "shield_delta_u": t(delta), "shield_status": t(status, torch.int64),
                "shield_fallback": t(fallback, torch.bool),
                "shield_action_nominal": t(u_nom, torch.float32, 2),
                "shield_action_filtered": t(u, torch.float32, 2)}
        truncated = torch.as_tensor(self.vec.world.t >= self.vec.world.max_cycles, device=dev).reshape(E, 1)
        terminated = torch.zeros_like(truncated)
        robot = {"observation": t(obs, torch.float32, obs.shape[-1]), "info": info,
                 "done": truncated.unsqueeze(1).expand(E, n, 1).clone(),
                 "terminated": terminated.unsqueeze(1).expand(E, n, 1).clone(),
                 "truncated": truncated.unsqueeze(1).expand(E, n, 1).clone()}
        if reward is not None:
            robot["reward"] = t(reward, torch.float32, 1)
        return TensorDict({GROUP: TensorDict(robot, batch_size=(E, n), device=dev), "done": truncated.clone(),
                           "terminated": terminated, "truncated": truncated},
                          batch_size=(E,), device=dev)
