"""tandem: learning to plan and schedule reinforcement-learned bimanual skills."""

__version__ = "0.1.0"
