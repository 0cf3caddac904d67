"""Adapters from the dm_control task to PettingZoo (per robot) and Gymnasium (joint action)."""
