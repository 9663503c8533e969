"""A Stable-Baselines3 ``VecEnv`` whose envs live in Ray actors: ``python -m training.train … --backend ray``.

Each env runs in its own Ray actor (one process, one CPU, one torch/BLAS thread: :func:`eval.ray_backend.init`),
on whichever node of the cluster Ray places it; the learner stays in the driver. The actor behaves exactly as
SB3's ``SubprocVecEnv`` worker does (the same commands; an env that ends is reset in the worker and its last
observation goes to ``info["terminal_observation"]``), so training, checkpoints, ``VecNormalize`` and
``--resume`` work unchanged. Steps are sent to all actors at once (``step_async``) and collected together
(``step_wait``). What crosses the network per step: the action and (observation, reward, done, info) of each env.

What is pickled to an actor: the env factory (:class:`training.envs.EnvFactory`: env id, env kwargs, the monitor
file path — written on the node that runs the actor, so keep run directories on a shared file system on a
cluster, or the monitor logs stay on the workers' nodes).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn
from stable_baselines3.common.vec_env.subproc_vec_env import _stack_obs

__all__ = ["RayVecEnv"]


class _EnvActor:
    """The body of one Ray actor: one env, driven by the commands of SB3's subprocess worker."""

    def __init__(self, env_fn: Callable[[], gym.Env]):
        from stable_baselines3.common.vec_env.patch_gym import _patch_env

        from eval.ray_backend import pin_threads

        pin_threads()
        import rus_gym  # noqa: F401  (registers the suite's env ids in this worker)

        self.env = _patch_env(env_fn())

    def spaces(self) -> tuple[gym.Space[Any], gym.Space[Any], str | None]:
        return self.env.observation_space, self.env.action_space, self.env.render_mode

    def step(self, action: Any) -> tuple[Any, float, bool, dict[str, Any], dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        done = terminated or truncated
        info["TimeLimit.truncated"] = truncated and not terminated
        reset_info: dict[str, Any] = {}
        if done:
            info["terminal_observation"] = observation
            observation, reset_info = self.env.reset()
        return observation, float(reward), bool(done), info, reset_info

    def reset(self, seed: int | None, options: dict[str, Any] | None) -> tuple[Any, dict[str, Any]]:
        return self.env.reset(seed=seed, **({"options": options} if options else {}))

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    def env_method(self, name: str, args: Sequence[Any], kwargs: dict[str, Any]) -> Any:
        return self.env.get_wrapper_attr(name)(*args, **kwargs)

    def get_attr(self, name: str) -> Any:
        return self.env.get_wrapper_attr(name)

    def has_attr(self, name: str) -> bool:
        try:
            self.env.get_wrapper_attr(name)
            return True
        except AttributeError:
            return False

    def set_attr(self, name: str, value: Any) -> None:
        setattr(self.env, name, value)

    def is_wrapped(self, wrapper_class: type[gym.Wrapper]) -> bool:
        from stable_baselines3.common.env_util import is_wrapped

        return is_wrapped(self.env, wrapper_class)


class RayVecEnv(VecEnv):
    """``len(env_fns)`` envs, each in a Ray actor (see the module docstring). ``address``: a running cluster
    (``"auto"``, ``"HOST:PORT"``); default: the Ray instance this process joined, else a local one."""

    def __init__(self, env_fns: list[Callable[[], gym.Env]], address: str | None = None,
                 modules: Sequence[str] = ()):
        from eval.ray_backend import init

        if not env_fns:
            raise ValueError("env_fns=[] is empty; allowed: at least one env factory")
        self._ray = init(address, modules=modules)
        actor_cls = self._ray.remote(num_cpus=1)(_EnvActor)
        self.actors = [actor_cls.remote(fn) for fn in env_fns]
        self.waiting = False
        self.closed = False
        self._refs: list[Any] = []
        observation_space, action_space, render_mode = self._get(self.actors[0].spaces.remote())
        super().__init__(len(env_fns), observation_space, action_space)
        self.render_mode = render_mode

    def _get(self, refs: Any) -> Any:
        try:
            return self._ray.get(refs)
        except self._ray.exceptions.RayTaskError as exc:  # the env's own exception, as SubprocVecEnv shows it
            raise exc.as_instanceof_cause() from None

    def step_async(self, actions: np.ndarray) -> None:
        self._refs = [a.step.remote(act) for a, act in zip(self.actors, actions, strict=True)]
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        results = self._get(self._refs)
        self.waiting = False
        obs, rews, dones, infos, self.reset_infos = zip(*results, strict=True)  # type: ignore[assignment]
        return _stack_obs(obs, self.observation_space), np.stack(rews), np.stack(dones), list(infos)

    def reset(self) -> VecEnvObs:
        refs = [a.reset.remote(self._seeds[i], self._options[i]) for i, a in enumerate(self.actors)]
        obs, self.reset_infos = zip(*self._get(refs), strict=True)  # type: ignore[assignment]
        self._reset_seeds()
        self._reset_options()
        return _stack_obs(obs, self.observation_space)

    def close(self) -> None:
        if self.closed:
            return
        if self.waiting:
            self._ray.wait(self._refs, num_returns=len(self._refs))
        try:
            self._ray.get([a.close.remote() for a in self.actors])
        finally:
            for a in self.actors:
                self._ray.kill(a)
            self.closed = True

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None for _ in self.actors]
        return list(self._get([a.render.remote() for a in self.actors]))

    def _targets(self, indices: VecEnvIndices) -> list[Any]:
        return [self.actors[i] for i in self._get_indices(indices)]

    def has_attr(self, attr_name: str) -> bool:
        return all(self._get([a.has_attr.remote(attr_name) for a in self.actors]))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return list(self._get([a.get_attr.remote(attr_name) for a in self._targets(indices)]))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._get([a.set_attr.remote(attr_name, value) for a in self._targets(indices)])

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        refs = [a.env_method.remote(method_name, method_args, method_kwargs) for a in self._targets(indices)]
        return list(self._get(refs))

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return list(self._get([a.is_wrapped.remote(wrapper_class) for a in self._targets(indices)]))
