"""Scripted-expert episodes put into SAC's replay buffer before learning (``--demos N``).

Off-policy learning from a few demonstrations (as in DDPGfD) shows the critic what
grasping, lifting and placing are worth, which random exploration rarely finds in a
150k-step budget. The episodes run through the training environment itself, so their
rewards are the run's training reward (for RLIHF: the decoded feedback on the expert's
motion, as if the person had watched it). They start from their own seeds, apart from
training and evaluation seeds, and they are not training steps: they do not count toward
``--steps``, the w_hf schedule or the episode log.
"""

from __future__ import annotations

import numpy as np

from rlihf_cli.sim.expert import expert_actions

DEMO_SEED_BASE = 2_000_000
"""Demo episode i of a run with seed s starts from seed DEMO_SEED_BASE + 1000 s + i."""


def demo_seed(run_seed: int, episode: int) -> int:
    return DEMO_SEED_BASE + 1000 * run_seed + episode


def add_expert_demos(model, env, episodes: int, run_seed: int) -> dict:
    """Roll the scripted expert out ``episodes`` times in ``env`` into ``model.replay_buffer``.

    ``env`` is the run's (time-limited, training-reward) environment; the buffer receives
    what SB3's own collection would store: the terminal observation as the next
    observation, and a time-limit end marked as a truncation, not a terminal state.
    """
    transitions = successes = 0
    for i in range(episodes):
        observation, _ = env.reset(seed=demo_seed(run_seed, i))
        expert = expert_actions(env)
        done = False
        while not done:
            action = expert()
            next_observation, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            info = dict(info, **{"TimeLimit.truncated": truncated and not terminated})
            model.replay_buffer.add(
                observation[None], next_observation[None], action[None], np.array([reward], dtype=np.float32),
                np.array([done]), [info],
            )
            observation = next_observation
            transitions += 1
        successes += bool(terminated)
    return {"episodes": episodes, "transitions": transitions, "successes": successes}
