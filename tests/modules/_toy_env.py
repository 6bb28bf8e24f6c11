"""A batched toy env with partial resets, shared by the inference-wrapper tests."""
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

OBS, ACT = 3, 2


class ToyEnv(EnvBase):
    """obs_t = [t, sin(t + 3 i), episode count of sub-env i]; reward 1 + 0.1 * sum(action);
    sub-env i ends its episodes after ``lengths[i]`` steps (partial resets)."""

    def __init__(self, lengths):
        super().__init__(batch_size=torch.Size([len(lengths)]))
        n = len(lengths)
        self.lengths = torch.tensor(lengths)
        self.t = torch.zeros(n, dtype=torch.long)
        self.episode = torch.zeros(n, dtype=torch.long)
        self.observation_spec = Composite(observation=Unbounded(shape=(n, OBS)), shape=(n,))
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, ACT))
        self.reward_spec = Unbounded(shape=(n, 1))
        self.full_done_spec = Composite(
            done=Categorical(2, shape=(n, 1), dtype=torch.bool),
            terminated=Categorical(2, shape=(n, 1), dtype=torch.bool), shape=(n,),
        )

    @staticmethod
    def true_obs(t, i, episode):
        t = torch.as_tensor(t, dtype=torch.float32)
        return torch.stack([t, torch.sin(t + 3 * i), torch.as_tensor(episode, dtype=torch.float32).expand_as(t)], -1)

    def _out(self):
        i = torch.arange(self.batch_size[0])
        done = (self.t >= self.lengths).unsqueeze(-1)
        return TensorDict({"observation": self.true_obs(self.t, i, self.episode), "done": done,
                           "terminated": done.clone()}, self.batch_size)

    def _reset(self, td=None, **kw):
        reset = None if td is None else td.get("_reset", None)
        reset = torch.ones(self.batch_size, dtype=torch.bool) if reset is None else reset.reshape(-1)
        self.episode = self.episode + (reset & (self.t > 0)).long()
        self.t = torch.where(reset, torch.zeros_like(self.t), self.t)
        return self._out()

    def _step(self, td):
        self.t = self.t + 1
        out = self._out()
        out["reward"] = 1 + 0.1 * td["action"].sum(-1, keepdim=True)
        return out

    def _set_seed(self, seed):
        return seed
