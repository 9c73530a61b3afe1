"""Reinforcement learning: the training reward, SAC training with checkpoints, and (later) evaluation."""
