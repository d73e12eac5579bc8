"""``MultiTaskSAC``: SB3's SAC with one entropy temperature per task, random-shift augmentation and
an encoder trained by the critic (see :mod:`agents.mtsac.networks`).

The update is SB3's ``SAC.train`` with three changes: (1) ``log_ent_coef`` is a vector with one
entry per task (sub-env), indexed by each sample's task, as in MT-SAC (Yu et al., Meta-World);
(2) the sampled images (pixel mode) are randomly shifted (DrQ) before every use; (3) the encoder runs once
per batch for the critic (with gradient) and its detached features feed the actor, instead of
SB3's five encoder passes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from torch.nn import functional as F

from agents.mtsac.networks import random_shift


class MultiTaskSAC(SAC):
    """SAC over a vector env with one sub-env per task; ``n_temperatures`` entropy temperatures.

    ``n_temperatures`` is the number of tasks (one temperature each) or 1 (one shared).
    """

    def __init__(self, *args: Any, n_temperatures: int = 1, aug_pad: int = 0, alpha_lr: float = 1e-4, **kwargs: Any):
        self.n_temperatures = int(n_temperatures)
        self.aug_pad = int(aug_pad)
        self.alpha_lr = float(alpha_lr)
        self.last_losses: dict[str, float] = {}
        # no update until the replay holds this many transitions (summed over the tasks); set when a
        # run resumes without its replay, so that it refills before learning (SB3's learning_starts
        # counts env steps since the run began, and would update on an almost empty buffer)
        self.replay_warmup = 0
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.log_ent_coef is None:
            raise ValueError("MultiTaskSAC learns its temperatures: give ent_coef='auto' or 'auto_<init>'")
        init = float(th.exp(self.log_ent_coef.detach()).item())
        if self.n_temperatures not in (1, self.n_envs):
            raise ValueError(
                f"n_temperatures must be 1 or the number of tasks ({self.n_envs}), got {self.n_temperatures}"
            )
        self.log_ent_coef = th.full((self.n_temperatures,), float(np.log(init)), device=self.device).requires_grad_()
        self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.alpha_lr)

    def temperatures(self) -> np.ndarray:
        """The current entropy temperature of each task (or the shared one)."""
        return th.exp(self.log_ent_coef.detach()).cpu().numpy()

    def _augment(self, obs: dict[str, th.Tensor]) -> dict[str, th.Tensor]:
        if "pixels" not in obs:  # the state vector is not augmented
            return obs
        return {"pixels": random_shift(obs["pixels"], self.aug_pad), "tokens": obs["tokens"]}

    def _actor_from_features(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Sampled action and its log-probability from already extracted (detached) features."""
        latent = self.actor.latent_pi(features)
        mean = self.actor.mu(latent)
        log_std = th.clamp(self.actor.log_std(latent), LOG_STD_MIN, LOG_STD_MAX)
        actions, log_prob = self.actor.action_dist.log_prob_from_params(mean, log_std)
        return actions, log_prob.reshape(-1, 1)

    def _features(self, critic, obs: dict[str, th.Tensor]) -> th.Tensor:
        return critic.extract_features(obs, critic.features_extractor)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if self.replay_buffer.size() * self.n_envs < self.replay_warmup:  # type: ignore[union-attr]
            return  # refilling the replay of a resumed run (the policy acts meanwhile)
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        history: dict[str, list[float]] = {"actor": [], "critic": [], "alpha_loss": [], "q": [], "entropy": []}
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size)  # type: ignore[union-attr]
            obs, next_obs = self._augment(data.observations), self._augment(data.next_observations)
            task = data.task_indices if self.n_temperatures > 1 else th.zeros_like(data.task_indices)
            log_alpha = self.log_ent_coef[task].reshape(-1, 1)
            alpha = th.exp(log_alpha.detach())

            # critic (and encoder) update
            features = self._features(self.critic, obs)
            with th.no_grad():
                next_actions, next_log_prob = self._actor_from_features(self._features(self.critic, next_obs))
                target_features = self._features(self.critic_target, next_obs)
                target_in = th.cat([target_features, next_actions], dim=1)
                next_q = th.min(th.cat([q(target_in) for q in self.critic_target.q_networks], dim=1), 1, keepdim=True)[
                    0
                ]
                target_q = data.rewards + (1 - data.dones) * self.gamma * (next_q - alpha * next_log_prob)
            q_in = th.cat([features, data.actions], dim=1)
            current_q = [q(q_in) for q in self.critic.q_networks]
            critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            # actor update on the encoder's detached features (the encoder is the critic's)
            detached = features.detach()
            actions_pi, log_prob = self._actor_from_features(detached)
            pi_in = th.cat([detached, actions_pi], dim=1)
            q_pi = th.min(th.cat([q(pi_in) for q in self.critic.q_networks], dim=1), 1, keepdim=True)[0]
            actor_loss = (alpha * log_prob - q_pi).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            # one temperature per task: each sample pulls its own task's temperature
            alpha_loss = -(log_alpha * (log_prob.detach() + self.target_entropy)).mean()
            self.ent_coef_optimizer.zero_grad()
            alpha_loss.backward()
            self.ent_coef_optimizer.step()

            if self._n_updates % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            self._n_updates += 1
            history["actor"].append(actor_loss.item())
            history["critic"].append(critic_loss.item())
            history["alpha_loss"].append(alpha_loss.item())
            history["q"].append(current_q[0].mean().item())
            history["entropy"].append(-log_prob.mean().item())
        self.last_losses = {f"train/{k}": float(np.mean(v)) for k, v in history.items()}
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
