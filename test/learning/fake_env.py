"""A tiny stand-in for Go1JoystickEnv with the same API: observations are pure functions of
(seed, episode, step); the reward is high when the action matches a fixed linear map of the state."""
from __future__ import annotations

import numpy as np

from flycns_bridge import counter_rng


class FakeEnv:
    def __init__(self, num_envs: int = 16, seed: int = 0, episode_length: int = 30):
        self.num_envs, self.seed, self.episode_length = num_envs, seed, episode_length
        self.episode_ids = np.arange(num_envs, dtype=np.int64)
        self.step_in_episode = np.zeros(num_envs, dtype=np.int64)
        w = np.random.default_rng(123).normal(size=(48, 12)) / np.sqrt(48)
        self.w = w

    def _obs(self):
        u = counter_rng.uniform(self.seed, self.episode_ids[:, None], self.step_in_episode[:, None], 7, np.arange(48)[None])
        state = (2 * u - 1).astype(np.float32) * 1.7
        priv = np.concatenate([state, np.zeros((self.num_envs, 75), np.float32)], 1)
        return {"state": state, "privileged": priv}

    def reset(self):
        self.step_in_episode[:] = 0
        self._state = self._obs()
        return self._state

    def step(self, action):
        target = np.tanh(self._state["state"] @ self.w)
        reward = np.exp(-4.0 * np.mean((np.clip(action, -1, 1) - target) ** 2, axis=1)).astype(np.float32)
        self.step_in_episode += 1
        truncated = self.step_in_episode >= self.episode_length
        terminated = np.zeros(self.num_envs, bool)
        final = self._obs()["privileged"]
        done = truncated | terminated
        if done.any():
            self.episode_ids[done] += self.num_envs
            self.step_in_episode[done] = 0
        self._state = self._obs()
        info = dict(terminated=terminated, truncated=truncated, final_privileged=final,
                    episode_ids=self.episode_ids.copy(), step_in_episode=self.step_in_episode.copy())
        return self._state, reward, done, info

    def get_state(self):
        return dict(ids=self.episode_ids.copy(), steps=self.step_in_episode.copy())

    def set_state(self, s):
        self.episode_ids[:] = s["ids"]
        self.step_in_episode[:] = s["steps"]
        self._state = self._obs()
