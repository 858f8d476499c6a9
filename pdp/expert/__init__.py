"""Expert tracking policies trained with PPO."""
