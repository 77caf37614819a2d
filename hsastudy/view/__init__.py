"""The participant's view: the camera picture and the window."""
