"""hsastudy: run, log and analyse a haptic shared-autonomy teleoperation study end to end."""

__version__ = "0.2.0"
