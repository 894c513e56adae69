"""Batched environments and their gymnasium / stable-baselines3 adapters."""
